"""The shared collision helper catches what it is for: a chord that cuts an
obstacle corner between two free states, a state inside an obstacle, NaN states;
and it does not count a trajectory resting at the goal."""

import numpy as np
import shapely

from helpers import chords_into_boxes, collisions, collisions_sampled

# an L-shaped free space: the square [0, 2]^2 minus the corner square [1, 2]^2
FREE = shapely.box(0, 0, 2, 2).difference(shapely.box(1, 1, 2, 2))


def test_chord_cutting_a_corner_is_caught():
    # both states are free, the straight segment between them crosses the obstacle
    p = np.array([[[0.5, 1.8], [1.8, 0.5]]])
    c = collisions(FREE, p)
    assert c.states == 0 and c.chords == 1 and c.trajectories == (0,)
    assert c  # truthy: something collided
    # the same chord sampled at 7 interior points by a membership predicate
    inside = lambda q: shapely.intersects_xy(FREE, q[:, 0], q[:, 1])  # noqa: E731
    s = collisions_sampled(inside, p, per_chord=7)
    assert s.states == 0 and s.chords == 1
    # a chord through the obstacle's corner point only stays in the closed free space
    assert not collisions(FREE, np.array([[[0.5, 1.5], [1.5, 0.5]]]))


def test_states_nan_and_resting_trajectories():
    good = [[0.2, 0.2], [0.9, 0.9], [0.9, 1.9], [0.9, 1.9], [0.9, 1.9]]  # ends at rest
    on_boundary = [[0.0, 0.5], [1.0, 1.0], [2.0, 1.0], [2.0, 1.0], [2.0, 1.0]]  # closed set
    bad_state = [[0.2, 0.2], [1.5, 1.5], [0.5, 0.5], [0.5, 0.5], [0.5, 0.5]]
    nan = [[0.2, 0.2], [np.nan, 0.3], [0.5, 0.5], [0.5, 0.5], [0.5, 0.5]]
    p = np.array([good, on_boundary, bad_state, nan])
    c = collisions(FREE, p)
    assert c.trajectories == (2, 3)
    assert c.states == 2  # the state in the obstacle and the NaN one
    assert c.chords == 2  # both chords of trajectory 2 cross the obstacle
    assert c.n_chords == 2 + 2 + 2 + 0  # resting and NaN-adjacent chords are not chords
    assert not collisions(FREE, p[:2])


def test_chords_into_boxes():
    box = [np.array([[1.0, 2.0], [1.0, 2.0], [0.0, 1.0]])]
    # clips the box's (x, y) corner at z = 0.5 with both ends and the midpoint outside
    clip = [[0.9, 1.6, 0.5], [1.6, 0.9, 0.5]]
    assert np.all(np.abs(np.mean(clip, axis=0) - [1.25, 1.25, 0.5]) < 1e-12)
    along_face = [[0.5, 1.0, 0.5], [2.5, 1.0, 0.5]]  # on the face y = 1: not inside
    miss = [[0.0, 0.0, 0.5], [0.5, 3.0, 0.5]]
    p = np.array([clip, along_face, miss])
    assert chords_into_boxes(p, box) == 1
    assert chords_into_boxes(p[1:], box) == 0
