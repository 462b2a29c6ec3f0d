"""Nonholonomic geometry: Lie brackets, the control Lie algebra flag, degree of
nonholonomy, regular and singular points, privileged coordinates, the nilpotent
approximation, ball-box, and the car with n trailers.

```python
from jaxfield import nonholonomic as nh
sys = nh.car_with_trailers(n=2)
nh.growth_vector(sys, q)            # (dim L^1(q), dim L^2(q), ...)
nh.degree_of_nonholonomy(sys, q)
nh.is_regular(sys, q); nh.beta_sequence(sys, q); nh.weights(sys, q)
nh.privileged_coordinates(sys, q); nh.nilpotent_approximation(sys, q)
```

Brackets at points are computed exactly (float64) by truncated Taylor arithmetic
(host side, numpy); [`bracket`][jaxfield.nonholonomic.bracket] returns a JAX function
that jits and vmaps.
"""

from ._system import (
    ControlSystem as ControlSystem,
    brockett as brockett,
    car as car,
    car_with_trailers as car_with_trailers,
    chained_form as chained_form,
    polynomial_example_chain as polynomial_example_chain,
    polynomial_example_plane as polynomial_example_plane,
    r2_example as r2_example,
    r3_example as r3_example,
    unicycle as unicycle,
)
from ._brackets import (
    active_variables as active_variables,
    bracket as bracket,
    bracket_values as bracket_values,
    hall_basis as hall_basis,
    iterated_bracket as iterated_bracket,
    left_normed as left_normed,
    lyndon_words as lyndon_words,
    right_normed as right_normed,
    tree_length as tree_length,
    tree_str as tree_str,
)
from ._flag import (
    DEFAULT_RTOL as DEFAULT_RTOL,
    Flag as Flag,
    adapted_basis as adapted_basis,
    beta_sequence as beta_sequence,
    degree_of_nonholonomy as degree_of_nonholonomy,
    flag as flag,
    growth_vector as growth_vector,
    growth_vectors as growth_vectors,
    is_regular as is_regular,
    satisfies_chow as satisfies_chow,
    weights as weights,
)
from ._privileged import (
    PrivilegedCoordinates as PrivilegedCoordinates,
    nilpotent_approximation as nilpotent_approximation,
    nonholonomic_order as nonholonomic_order,
    privileged_coordinates as privileged_coordinates,
)
from ._trailers import (
    all_perpendicular as all_perpendicular,
    fibonacci as fibonacci,
    jean_angles as jean_angles,
    jean_beta as jean_beta,
    trailer_singular as trailer_singular,
    well_controllable_basis as well_controllable_basis,
)
from ._ballbox import (
    BallBox as BallBox,
    degree_map as degree_map,
    growth_map as growth_map,
    reachable_box as reachable_box,
)
from ._tracking import (
    CarLike as CarLike,
    CurvatureCheck as CurvatureCheck,
    TrackingError as TrackingError,
    TrackRollout as TrackRollout,
    Unicycle as Unicycle,
    curvature_check as curvature_check,
    field_curvature as field_curvature,
    heading_of as heading_of,
    replay as replay,
    track as track,
)
from ._chained import (
    ChainedFormError as ChainedFormError,
    chained_domain as chained_domain,
    chained_inputs as chained_inputs,
    from_chained as from_chained,
    inputs_from_chained as inputs_from_chained,
    to_chained as to_chained,
)
from ._steering import (
    SinPath as SinPath,
    SteeringError as SteeringError,
    SteerPath as SteerPath,
    count_cusps as count_cusps,
    lemma71_bound as lemma71_bound,
    reeds_shepp as reeds_shepp,
    steer_sin as steer_sin,
    steer_sin_car as steer_sin_car,
)
from ._approximate import (
    ApproximationError as ApproximationError,
    FeasiblePath as FeasiblePath,
    Feasibility as Feasibility,
    approximate_holonomic as approximate_holonomic,
    approximate_path as approximate_path,
    check_feasible as check_feasible,
    holonomic_path as holonomic_path,
    metric_complexity as metric_complexity,
)
