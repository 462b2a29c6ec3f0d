"""jaxfield: smooth, collision-free feedback vector fields over cell decompositions, in JAX.

```python
import jaxfield as jf
env = jf.load_environment("map.geojson")
field = jf.build_field(env)
v = jf.evaluate(field, points)
r = jf.rollout(field, starts, dt=0.02, steps=2000)
```
"""

from ._errors import (
    CoordinatePrecisionWarning as CoordinatePrecisionWarning,
    DecompositionError as DecompositionError,
    EmptyFreeSpaceError as EmptyFreeSpaceError,
    EnvironmentError as EnvironmentError,
    EnvironmentFormatError as EnvironmentFormatError,
    FieldFileError as FieldFileError,
    GoalError as GoalError,
    InvalidGeometryError as InvalidGeometryError,
    JaxfieldError as JaxfieldError,
    NonFiniteCoordinateError as NonFiniteCoordinateError,
    PlanError as PlanError,
    SelfIntersectionError as SelfIntersectionError,
    StartError as StartError,
    UnreachableCellsWarning as UnreachableCellsWarning,
)
# 1. geometry: maps, decompositions, cell complexes
from ._geometry.env import (
    Environment as Environment,
    example_environment as example_environment,
    load_environment as load_environment,
)
from ._geometry.occupancy import (
    OccupancyGrid as OccupancyGrid,
    Scenarios as Scenarios,
    load_occupancy_grid as load_occupancy_grid,
    load_scenarios as load_scenarios,
    read_movingai_map as read_movingai_map,
    read_ros_map as read_ros_map,
)
from ._geometry.complex import CellComplex as CellComplex
from ._geometry.geodesic import (
    Geodesic as Geodesic,
    geodesic as geodesic,
    geodesic_distance as geodesic_distance,
)
from ._geometry.decompose.nd import (
    decompose_arrangement as decompose_arrangement,
    decompose_boxes as decompose_boxes,
    decompose_sampled as decompose_sampled,
)
# 2. the discrete plan
from ._plan import Plan as Plan, make_plan as make_plan
# 3-5. the packed field: arrays, parameters, evaluation
from ._field.types import Field as Field, FieldGeometry as FieldGeometry, FieldParams as FieldParams
from ._field.assemble import pack as pack
from ._field.params import CELL_FIELDS as CELL_FIELDS, FACE_FIELDS as FACE_FIELDS
from ._field.evaluate import evaluate as evaluate, locate as locate
from ._field.io import load_field as load_field, save_field as save_field
from ._shard import make_mesh as make_mesh, replicate as replicate, shard_points as shard_points
# 6. trajectories
from ._rollout import Rollout as Rollout, rollout as rollout
# 7. checks: exact (certify) and sampled (check_field)
from ._checks.certify import (
    Certificate as Certificate,
    CertificationError as CertificationError,
    Violation as Violation,
    certify as certify,
)
from ._checks.sampled import FieldCheck as FieldCheck, check_field as check_field
# 8. the pipeline in one call
from ._build import build_field as build_field, decompose as decompose
# 9. tuning and changing environments
from ._dynamic import (
    add_obstacle as add_obstacle,
    faces_crossing as faces_crossing,
    remove_obstacle as remove_obstacle,
    with_faces as with_faces,
    with_goal as with_goal,
)
from ._tune import (
    Parameterization as Parameterization,
    TuneHistory as TuneHistory,
    TuneStep as TuneStep,
    Unconstrained as Unconstrained,
    make_step as make_step,
    parameterize as parameterize,
    tune as tune,
)
from . import losses as losses
# 10. extensions built on the core
from . import cad as cad

__version__ = "0.1.0"
