"""Collision checks shared by the convergence tests (host side: numpy + shapely).

What the user receives is the saved states and the straight segments (chords)
between consecutive ones, so a trajectory is collision-free only if every saved
state lies in the closed free space and every chord is covered by it. In 2-D the
test is exact (shapely on the environment's polygons, never the library's own
point location); for curved (CAD) or d > 2 obstacles, where the free space is
given by a membership predicate only, every state and `per_chord` evenly spaced
interior points of every chord are tested.

Import from tests as `from helpers import collisions` (pytest puts `tests/` on
`sys.path`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely

__all__ = ["Collisions", "chords_into_boxes", "collisions", "collisions_sampled",
           "shared", "subprocess_env"]

_SHARED: list = []  # the padded sizes of `shared` in this process
#: the least sizes `shared` pads to: every map of the property and fuzz tests fits
SHARED_FLOOR = dict(cells=128, faces=12, slots=1536, grid_rows=512, grid_cols=6, overflow_cols=16)


def shared(field):
    """`field` padded to sizes shared with the fields padded before it in this test
    process (`jaxfield._field.pack.pad_field`), so that the random maps of a property
    test run the programs compiled for the first one instead of compiling their own.
    The public functions do the same for small work (`pack.in_process`), with sizes
    fitted to each map; these start from `SHARED_FLOOR`, so that every map of the
    property and fuzz tests fits the first sizes. Evaluations and rollouts equal
    the field's (`tests/test_cache.py` checks it)."""
    from jaxfield._field import pack
    from jaxfield._field.pack import SHAPE_KEYS, field_shapes, headroom, pad_field

    have = field_shapes(field)
    target = pack._smallest_fit(have, _SHARED, max_padding=None)
    if target is None:
        want = headroom(have)
        for k, v in SHARED_FLOOR.items():
            want[k] = max(want[k], v)
        for r in _SHARED:  # grow past every earlier size, so later maps fit too
            if r["dim"] == have["dim"] and r["dtype"] == have["dtype"] \
                    and (r["edge_cols"] == 0) == (have["edge_cols"] == 0):
                want.update({k: max(want[k], r[k]) for k in SHAPE_KEYS})
        want["slots"] = max(want["slots"], want["cells"] * want["faces"])
        _SHARED.append(want)
        target = want
    if target not in pack._SIZES:  # the public functions then run it as it is
        pack._SIZES.append(target)
    return pad_field(field, target)


def subprocess_env(**extra) -> dict:
    """`os.environ` plus `extra` for a Python subprocess of a test, with the suite's
    persistent compilation cache (conftest's, when on) passed on through JAX's own
    environment variables, so that a second run of the suite loads the programs
    the subprocess compiled."""
    import os

    import jax

    env = dict(os.environ, **extra)
    cache = jax.config.jax_compilation_cache_dir
    if cache:
        env.update(JAX_COMPILATION_CACHE_DIR=str(cache),
                   JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0",
                   JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES="0")
    return env


@dataclass(frozen=True)
class Collisions:
    """Counts of what left the free space.

    Attributes:
        states: saved states outside the free space (NaN states included).
        chords: segments between consecutive saved states not covered by it
            (for `collisions_sampled`: with a sampled interior point outside).
        trajectories: indices of the trajectories with a bad state or chord.
        n_states: saved states checked.
        n_chords: non-degenerate chords checked (a trajectory resting at the goal
            repeats its last state; those zero-length chords are its states).
    """

    states: int
    chords: int
    trajectories: tuple
    n_states: int
    n_chords: int

    def __bool__(self) -> bool:  # truthy when something collided
        return bool(self.states or self.chords)

    def __str__(self) -> str:
        return (f"{self.states} of {self.n_states} saved states and {self.chords} of "
                f"{self.n_chords} chords left the free space (trajectories "
                f"{list(self.trajectories[:10])}{' ...' if len(self.trajectories) > 10 else ''})")


def _as_positions(positions) -> np.ndarray:
    p = np.asarray(positions, dtype=np.float64)
    if p.ndim == 2:
        p = p[None]
    if p.ndim != 3:
        raise ValueError(f"positions must be (N, T, d), got shape {p.shape}")
    return p


def collisions(free, positions) -> Collisions:
    """Exact 2-D check of saved states and chords against `free` (a shapely
    polygon or multipolygon, the closed free space).

    `positions` is `(N, T, 2)` (a `Rollout.positions`). A trajectory's polyline is
    tested with `covered_by` first (one call per trajectory); only the polylines
    that fail are split into their segments to count the bad chords.
    """
    p = _as_positions(positions)
    n, t, d = p.shape
    if d != 2:
        raise ValueError(f"collisions needs 2-D positions, got d = {d}")
    shapely.prepare(free)
    finite = np.isfinite(p).all(axis=2)
    q = np.where(finite[..., None], p, 0.0)
    ok_state = finite & shapely.intersects_xy(free, q[..., 0], q[..., 1])
    seg = np.linalg.norm(np.diff(q, axis=1), axis=2) > 0
    seg &= finite[:, 1:] & finite[:, :-1]
    n_chords = int(seg.sum())
    bad_chords = np.zeros(n, dtype=int)
    moving = np.flatnonzero(seg.any(axis=1))
    if len(moving):
        lines = []
        for i in moving:  # drop the repeated states of a trajectory at rest
            keep = np.r_[True, np.linalg.norm(np.diff(q[i], axis=0), axis=1) > 0] & finite[i]
            lines.append(shapely.linestrings(q[i][keep]))
        covered = shapely.covered_by(np.asarray(lines, dtype=object), free)
        for i in moving[~covered]:
            a, b = q[i, :-1][seg[i]], q[i, 1:][seg[i]]
            segs = shapely.linestrings(np.stack([a, b], axis=1))
            bad_chords[i] = int((~shapely.covered_by(segs, free)).sum())
    bad_states = (~ok_state).sum(axis=1)
    bad = np.flatnonzero((bad_states > 0) | (bad_chords > 0))
    return Collisions(int(bad_states.sum()), int(bad_chords.sum()), tuple(int(i) for i in bad),
                      n * t, n_chords)


def collisions_sampled(is_free, positions, per_chord: int = 8) -> Collisions:
    """Check of saved states and chords by a membership predicate
    `is_free(points (M, d)) -> (M,) bool` (e.g. a CAD's polynomial signs).

    Every saved state is tested, and `per_chord` evenly spaced interior points of
    every chord (at t = k / (per_chord + 1)); a chord is bad when one of them is
    outside. Not exact for a chord that clips an obstacle between two samples.
    """
    p = _as_positions(positions)
    n, t, d = p.shape
    finite = np.isfinite(p).all(axis=2)
    q = np.where(finite[..., None], p, 0.0)
    ok_state = finite & np.asarray(is_free(q.reshape(-1, d)), bool).reshape(n, t)
    seg = np.linalg.norm(np.diff(q, axis=1), axis=2) > 0
    seg &= finite[:, 1:] & finite[:, :-1]
    a, b = q[:, :-1][seg], q[:, 1:][seg]
    s = np.arange(1, per_chord + 1) / (per_chord + 1)
    pts = a[:, None] + s[None, :, None] * (b - a)[:, None]
    inside = np.asarray(is_free(pts.reshape(-1, d)), bool).reshape(len(a), per_chord)
    bad_chords = np.zeros((n, t - 1), dtype=bool)
    bad_chords[seg] = ~inside.all(axis=1)
    bad_states = (~ok_state).sum(axis=1)
    per_traj = bad_chords.sum(axis=1)
    bad = np.flatnonzero((bad_states > 0) | (per_traj > 0))
    return Collisions(int(bad_states.sum()), int(per_traj.sum()), tuple(int(i) for i in bad),
                      n * t, int(seg.sum()))


def chords_into_boxes(positions, boxes) -> int:
    """Chords between consecutive saved states that enter an open axis-aligned box
    obstacle (exact, any d: the slab test). `boxes` is a list of `(d, 2)` arrays
    `[lo, hi]` per axis; `positions` `(N, T, d)`. Returns the number of such chords
    (a chord only touching a box's boundary does not enter it)."""
    p = _as_positions(positions)
    a, b = p[:, :-1].reshape(-1, p.shape[2]), p[:, 1:].reshape(-1, p.shape[2])
    u = b - a
    hit = np.zeros(len(a), dtype=bool)
    with np.errstate(divide="ignore", invalid="ignore"):
        for box in boxes:
            lo, hi = np.asarray(box, np.float64)[:, 0], np.asarray(box, np.float64)[:, 1]
            t1, t2 = (lo - a) / u, (hi - a) / u
            t_in = np.where(u != 0, np.minimum(t1, t2), np.where((a > lo) & (a < hi), -np.inf, np.inf))
            t_out = np.where(u != 0, np.maximum(t1, t2), np.where((a > lo) & (a < hi), np.inf, -np.inf))
            enter = np.maximum(t_in.max(axis=1), 0.0)
            leave = np.minimum(t_out.min(axis=1), 1.0)
            hit |= enter < leave
    return int(hit.sum())
