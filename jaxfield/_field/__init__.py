"""Layers 3-5, the packed field.

* `types.py`: the pytrees (`Field`, `FieldGeometry`, `FieldParams`, `FieldInfo`);
* `pack.py` (3): CellComplex + Plan -> the padded geometry arrays and the
  point-location grid (the only place shapes are chosen);
* `params.py` (4): every parameter decision - face slots, default attractors,
  the families of section IV-D and their admissible sets;
* `assemble.py` (4): `pack` = geometry arrays + default parameters -> `Field`;
* `kernel.py`, `locate.py`, `evaluate.py` (5): the one-point kernel, point
  location, and the jitted `evaluate` / `locate`;
* `io.py` (5): `save_field` / `load_field`.

See `docs/architecture.md` for the direction of the imports.
"""
