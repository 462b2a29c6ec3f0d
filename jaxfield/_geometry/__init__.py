"""Layer 1, the geometry (host side: numpy, shapely, scipy; nothing jitted).

* `env.py`: `Environment` - loading (GeoJSON, WKT), validation, cleaning,
  disc-robot inflation, the packaged example maps;
* `occupancy.py`: occupancy grids (ROS map_server YAML + image, MovingAI
  `.map`/`.scen`) and their conservative polygonisation (`env.py` imports it);
* `decompose/`: the free space split into convex cells (2-D: convex CDT +
  Hertel-Mehlhorn, triangles, trapezoids; n-D: boxes, arrangements, samples);
* `polytopes.py`: H-polytopes -> complex (`CellComplex.from_polytopes`);
* `complex.py`: `CellComplex`, the H-representation of the cells, their faces
  and the face adjacency.

Imports only `jaxfield._errors`; see `docs/architecture.md`.
"""
