"""The `jaxfield` command: demo, build, eval, rollout, plot, tune.

```
jaxfield demo [--out DIR] [--trajectories N] [--steps S] [--dt DT] [--seed K] [--quick]
jaxfield build MAP.geojson [--goal X Y] [--radius R] [--method M] [--plan P] --out field.npz
jaxfield eval field.npz points.npy --out v.npy
jaxfield rollout field.npz [--starts N | --starts-file F] [--dt DT] [--steps S]
                 [--save-every K] [--summary-only] [--chunk-size M] [--integrator I]
                 [--progress] --out traj.npz
jaxfield plot field.npz --out fig.png [--trajectories N | --rollout-file traj.npz]
jaxfield tune MAP.geojson|field.npz [--loss L] [--steps S] [--train N] [--test M]
              [--lr LR] [--horizon H] [--method M] --out tuned.npz
```

`jaxfield --no-cache COMMAND ...` (or `JAXFIELD_NO_CACHE=1`) turns off JAX's
persistent compilation cache, which is otherwise on for the command's duration
(in `$JAXFIELD_CACHE_DIR`, default `~/.cache/jaxfield/jax`; see `jaxfield._cache`).

Bad input (a `JaxfieldError`, a missing or unreadable file, a bad value) prints one
line `jaxfield: error: ...` on stderr and exits with status 2. `jaxfield demo` exits
with status 1 if any trajectory collides with an obstacle or fails to reach the goal.
Everything here runs on the host except the jitted `evaluate` / `rollout` calls.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
import warnings
from contextlib import contextmanager
from pathlib import Path

import numpy as np

__all__ = ["main"]

_PROG = "jaxfield"


# --------------------------------------------------------------------------------------
# small helpers
# --------------------------------------------------------------------------------------


@contextmanager
def _stage(label: str, quiet: bool = False):
    """Print `label...` then the seconds it took, on one line."""
    if not quiet:
        print(f"{label}...", end=" ", flush=True)
    t0 = time.perf_counter()
    try:
        yield
    except BaseException:
        if not quiet:
            print("failed", flush=True)
        raise
    if not quiet:
        print(f"{time.perf_counter() - t0:.2f} s", flush=True)


def _one_line(e: BaseException) -> str:
    if isinstance(e, OSError) and e.strerror:
        msg = f"{e.filename}: {e.strerror}" if e.filename else e.strerror
    else:
        msg = str(e) or type(e).__name__
    return " ".join(msg.split())


def _load_points(path) -> np.ndarray:
    """`(N, 2)` float64 points from a `.npy` file, or a `.csv` / text file (np.loadtxt)."""
    p = os.fspath(path)
    if not os.path.exists(p):
        raise FileNotFoundError(2, "no such points file", p)
    suffix = Path(p).suffix.lower()
    try:
        if suffix == ".npy":
            arr = np.load(p, allow_pickle=False)
        elif suffix == ".csv":
            arr = np.loadtxt(p, delimiter=",", ndmin=2)
        else:
            arr = np.loadtxt(p, ndmin=2)
    except (ValueError, OSError, EOFError) as e:
        raise ValueError(f"{p}: cannot read points ({_one_line(e)})") from None
    arr = np.asarray(arr)
    if not np.issubdtype(arr.dtype, np.number) or np.issubdtype(arr.dtype, np.complexfloating):
        raise ValueError(f"{p}: points must be real numbers, got dtype {arr.dtype}")
    if arr.ndim == 1 and arr.shape == (2,):
        arr = arr[None]
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise ValueError(f"{p}: points must have shape (N, 2), got {arr.shape}")
    return arr.astype(np.float64)


def _save_array(path, arr) -> None:
    p = os.fspath(path)
    if Path(p).suffix.lower() in (".csv", ".txt"):
        np.savetxt(p, arr, delimiter="," if p.lower().endswith(".csv") else " ")
    else:
        with open(p, "wb") as fh:  # np.save(path) would append ".npy" to other suffixes
            np.save(fh, arr)


def _parent_ok(path) -> Path:
    """The output path, after checking that its folder exists."""
    p = Path(path)
    if not p.parent.exists():
        raise FileNotFoundError(2, "the output folder does not exist", str(p.parent))
    return p


def _sample_free(free, n: int, rng, bounds, keep=None) -> np.ndarray:
    """`n` points uniform in a shapely free space (rejection sampling, `contains_xy`)."""
    import shapely

    lo, hi = np.asarray(bounds, dtype=np.float64)
    out, have = [], 0
    for _ in range(10_000):
        if have >= n:
            break
        p = rng.uniform(lo, hi, size=(max(4 * (n - have), 256), 2))
        ok = shapely.contains_xy(free, p[:, 0], p[:, 1]) if free is not None else True
        p = p[ok]
        if keep is not None and len(p):
            p = p[keep(p)]
        out.append(p)
        have += len(p)
    pts = np.concatenate(out) if out else np.zeros((0, 2))
    if len(pts) < n:
        raise ValueError(f"could only sample {len(pts)} of {n} start points in the free space")
    return pts[:n]


def _random_starts(field, n: int, rng) -> np.ndarray:
    """`n` random starts in the free space of the field's environment (or, without one,
    in the field's cells), restricted to cells connected to the goal."""
    import jaxfield as jf

    kind = np.asarray(field.geometry.cell_kind)

    def reachable(p):
        c = np.asarray(jf.locate(field, p))
        return (c >= 0) & (kind[np.maximum(c, 0)] >= 0)

    env = field.info.environment
    free = None if env is None else env.free
    bounds = env.bounds if env is not None else np.asarray(field.info.bounds)
    return _sample_free(free, n, rng, bounds, keep=reachable)


def _auto_steps(field, dt: float) -> int:
    """Enough RK4 steps for the slowest start: twice the longest planned path (the
    field has unit speed) plus two cell diameters, rounded up to 100. The plan's
    cost is a length for "dijkstra" and "geodesic", a number of cells for "bfs"."""
    info = field.info
    bounds = np.asarray(info.bounds if info.bounds is not None else [[0, 0], [1, 1]])
    diag = float(np.linalg.norm(bounds[1] - bounds[0]))
    plan, cx = info.plan, info.complex
    if plan is None or cx is None or not np.any(plan.reachable):
        length = 4 * diag
    else:
        cell = max(float(np.linalg.norm(np.ptp(v, axis=0))) for v in cx.vertices)
        cost = float(np.max(plan.cost[plan.reachable]))
        hops = cost if plan.method in ("dijkstra", "geodesic") else (cost + 1) * cell
        length = 2 * hops + 2 * cell
    return max(100, int(math.ceil(length / dt / 100.0)) * 100)


def _collisions(free, positions: np.ndarray):
    """Shapely check of trajectories `(N, T, 2)` against the free space.

    A trajectory collides if one of its states is not covered by the free space
    (closed set, NaN counts as outside) or if its polyline leaves it.
    Returns (colliding (N,) bool, number of points checked).
    """
    import shapely

    pos = np.asarray(positions, dtype=np.float64)
    n, t = pos.shape[:2]
    flat = pos.reshape(-1, 2)
    finite = np.all(np.isfinite(flat), axis=1)
    inside = np.zeros(len(flat), dtype=bool)
    inside[finite] = shapely.contains_xy(free, flat[finite, 0], flat[finite, 1])
    edge = np.flatnonzero(finite & ~inside)  # on the boundary is allowed (covers)
    if edge.size:
        inside[edge] = shapely.covers(free, shapely.points(flat[edge]))
    bad = ~inside.reshape(n, t).all(axis=1)
    if t >= 2:
        ok = ~bad
        if ok.any():
            lines = shapely.linestrings(pos[ok])
            bad[np.flatnonzero(ok)] = ~shapely.covers(free, lines)
    return bad, int(n * t)


def _device_name(dev) -> str:
    kind = str(getattr(dev, "device_kind", "") or "")
    return dev.platform if kind.lower() in ("", dev.platform) else f"{dev.platform} ({kind})"


def _field_line(field) -> str:
    info = field.info
    plan = info.plan
    unreachable = 0 if plan is None else plan.n_unreachable
    return (
        f"{field.n_cells} cells ({unreachable} unreachable), "
        f"up to {int(np.max(np.asarray(field.geometry.face_mask).sum(1)))} faces per cell"
    )


def _seconds_line(sec: dict) -> str:
    parts = ", ".join(f"{k} {v:.3f} s" for k, v in sec.items())
    return f"{sum(sec.values()):.3f} s ({parts})"


# --------------------------------------------------------------------------------------
# commands
# --------------------------------------------------------------------------------------


def _cmd_demo(args) -> int:
    import jax
    import jaxfield as jf
    from jaxfield.plot import figure, save_figure

    if args.trajectories < 0:
        raise ValueError(f"--trajectories must be >= 0, got {args.trajectories}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(args.seed)

    with _stage("loading the office map"):
        env = jf.example_environment("office")
    with _stage("building the field (decompose, route splits, plan, pack)"):
        field = jf.build_field(env)
    sec = dict(field.info.build_seconds)

    starts = [_sample_free(env.free, args.trajectories, rng, env.bounds)]
    n_map = 0 if env.starts is None else len(env.starts)
    if n_map:
        starts.append(np.asarray(env.starts))
    starts = np.concatenate(starts).astype(np.float64)
    n = len(starts)
    steps = args.steps if args.steps is not None else _auto_steps(field, args.dt)
    label = f"rolling out {n} trajectories ({steps} RK4 steps of dt={args.dt:g}, incl. compile)"
    with _stage(label):
        t0 = time.perf_counter()
        r = jf.rollout(field, starts, dt=args.dt, steps=steps)
        jax.block_until_ready(r.positions)
        rollout_s = time.perf_counter() - t0
    positions = np.asarray(r.positions)
    reached = np.asarray(r.reached)
    hit = np.asarray(r.steps_to_goal)

    with _stage("checking every rollout point and segment against the map with shapely"):
        colliding, n_checked = _collisions(env.free, positions)
    n_coll = int(colliding.sum())

    n_eval = 10**5 if args.quick else 10**6
    with _stage(f"measuring evaluation throughput ({n_eval:,} random points)"):
        lo, hi = env.bounds
        key = jax.random.PRNGKey(args.seed)
        pts = jax.random.uniform(key, (n_eval, 2), dtype=field.dtype)
        pts = pts * jax.numpy.asarray(hi - lo, field.dtype) + jax.numpy.asarray(lo, field.dtype)
        pts = jax.block_until_ready(pts)
        jf.evaluate(field, pts).block_until_ready()  # warm-up: compiles for this shape
        t0 = time.perf_counter()
        v = jf.evaluate(field, pts).block_until_ready()
        eval_s = time.perf_counter() - t0
    rate = n_eval / eval_s
    outside = float(np.mean(~np.all(np.isfinite(np.asarray(v)), axis=1)))

    fig_path = out / "field.png"
    with _stage("drawing the figure"):
        fig = figure(
            field,
            r,
            title=f"jaxfield demo: office map, {field.n_cells} cells, {n} trajectories",
        )
        save_figure(fig, fig_path, dpi=args.dpi)

    success = float(reached.mean()) if n else 1.0
    dev = jax.devices()[0]
    summary = {
        "map": "office",
        "cells": field.n_cells,
        "unreachable_cells": field.info.plan.n_unreachable,
        "build_seconds": sec,
        "build_total_seconds": sum(sec.values()),
        "trajectories": n,
        "random_starts": int(args.trajectories),
        "map_starts": n_map,
        "seed": args.seed,
        "dt": args.dt,
        "steps": steps,
        "reached": int(reached.sum()),
        "success_rate": success,
        "max_steps_to_goal": int(hit.max()) if n else 0,
        "collisions": n_coll,
        "points_checked": n_checked,
        "rollout_seconds_incl_compile": rollout_s,
        "eval_points": n_eval,
        "eval_seconds": eval_s,
        "eval_points_per_second": rate,
        "eval_outside_fraction": outside,
        "figure": str(fig_path),
        "jax_version": jax.__version__,
        "device": _device_name(dev),
        "dtype": str(field.dtype),
        "quick": bool(args.quick),
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")

    slow = int(hit.max()) if n and reached.any() else 0
    print()
    w, h = (env.bounds[1] - env.bounds[0]).tolist()
    dev_name = summary["device"]
    print(f"jaxfield demo: office map ({w:g} x {h:g} m), jax {jax.__version__} on {dev_name}")
    print(f"  cells          {_field_line(field)}")
    print(f"  build          {_seconds_line(sec)}")
    print(
        f"  evaluation     {rate:,.0f} points/s ({n_eval:,} random points in the bounds, "
        f"one call after a warm-up; {100 * outside:.1f}% outside)"
    )
    print(
        f"  trajectories   {n} ({args.trajectories} random + {n_map} from the map), "
        f"dt {args.dt:g}, {steps} steps, {rollout_s:.2f} s incl. compile"
    )
    print(
        f"  success rate   {success:.3f} ({int(reached.sum())}/{n} reached the goal; "
        f"slowest after {slow} steps = {slow * args.dt:.1f} s)"
    )
    print(
        f"  collisions     {n_coll} (shapely: {n_checked:,} points and {n} polylines "
        "checked against the free space)"
    )
    print(f"  figure         {fig_path}")
    print(f"  summary        {out / 'summary.json'}")
    if n_coll or success < 1.0:
        print(
            f"{_PROG}: demo FAILED: {n_coll} colliding trajectories, "
            f"{n - int(reached.sum())} that did not reach the goal in {steps} steps",
            file=sys.stderr,
        )
        return 1
    return 0


def _cmd_build(args) -> int:
    import jaxfield as jf

    out = _parent_ok(args.out)
    grid_options = {}
    if args.simplify:
        grid_options["simplify"] = args.simplify
    if args.resolution is not None:
        grid_options["resolution"] = args.resolution
    with _stage(f"loading {args.env}"):
        # the goal goes to the loader: on a grid map it picks the free component kept
        env = jf.load_environment(args.env, goal=args.goal, **grid_options)
    if env.goal is None:
        raise jf.GoalError(f"{args.env} has no goal feature: pass --goal X Y")
    if args.radius:
        with _stage(f"inflating the obstacles by radius {args.radius:g}"):
            env = env.inflate(args.radius)
    with _stage(f"building the field (method {args.method}, plan {args.plan})"):
        field = jf.build_field(env, method=args.method, plan=args.plan)
    with _stage(f"writing {out}"):
        jf.save_field(field, out)
    g = np.asarray(field.goal)
    print(f"cells        {_field_line(field)}")
    print(f"unreachable  {field.info.plan.n_unreachable} cells (not connected to the goal)")
    print(f"goal         ({g[0]:.6g}, {g[1]:.6g})")
    print(f"timings      {_seconds_line(field.info.build_seconds)}")
    print(f"wrote        {out}")
    return 0


#: the most work (points evaluated, or trajectory steps) a command pads its field for
#: (`_shared`): padded face slots and location candidates make a step up to ~2x
#: slower, which beyond ~10^7 trajectory steps (~4 s on a 2-core CPU) costs more
#: than the compile it saves
SHARE_POINTS = 20_000_000
SHARE_STEPS = 10_000_000


def _shared(args, field, work: int, limit: int):
    """`field` padded to sizes the compilation cache may already hold programs for
    (`jaxfield._field.pack.shared_shapes`), when the command's `work` is at most `limit`;
    as it is with the cache off or for bigger work."""
    from jaxfield._field.pack import shared_shapes

    cache = getattr(args, "cache_dir", None)
    return shared_shapes(field, cache) if work <= limit else field


def _cmd_eval(args) -> int:
    import jax
    import jaxfield as jf

    out = _parent_ok(args.out)
    pts = _load_points(args.points)
    field = _shared(args, jf.load_field(args.field), len(pts), SHARE_POINTS)
    with _stage(f"evaluating {len(pts):,} points (incl. compile)"):
        v = np.asarray(jax.block_until_ready(jf.evaluate(field, pts)), dtype=np.float64)
    _save_array(out, v)
    nan = int((~np.all(np.isfinite(v), axis=1)).sum())
    print(f"{len(pts)} points, {nan} outside the field (NaN rows); wrote {out}")
    return 0


class _ProgressBar:
    """A one-line text progress bar on stderr: `progress(done, total)` per chunk."""

    def __init__(self, total: int, width: int = 30):
        self.total, self.width, self.t0 = total, width, time.perf_counter()
        self(0, total)

    def __call__(self, done: int, total: int) -> None:
        frac = done / max(1, total)
        fill = int(round(self.width * frac))
        dt = time.perf_counter() - self.t0
        eta = f", ~{dt / frac - dt:.0f} s left" if 0 < frac < 1 else ""
        sys.stderr.write(f"\r[{'#' * fill}{'.' * (self.width - fill)}] {done}/{total} "
                         f"trajectories, {dt:.1f} s{eta}   ")
        sys.stderr.flush()

    def close(self) -> None:
        sys.stderr.write("\n")
        sys.stderr.flush()


def _cmd_rollout(args) -> int:
    import jax
    import jaxfield as jf

    out = _parent_ok(args.out)
    field = jf.load_field(args.field)
    starts = None if args.starts_file is None else _load_points(args.starts_file)
    n = len(starts) if starts is not None else 100 if args.starts is None else args.starts
    if n < 1:
        raise ValueError(f"--starts must be >= 1, got {n}")
    steps = args.steps if args.steps is not None else _auto_steps(field, args.dt)
    field = _shared(args, field, n * steps, SHARE_STEPS)
    if starts is None:
        starts = _random_starts(field, n, np.random.default_rng(args.seed))
    k = args.save_every
    steps = -(-steps // k) * k
    chunk = args.chunk_size
    if chunk is None and args.progress:
        chunk = max(1024, -(-len(starts) // 20))
    bar = _ProgressBar(len(starts)) if args.progress else None
    with _stage(f"rolling out {len(starts)} trajectories ({steps} steps of dt={args.dt:g})"):
        r = jf.rollout(field, starts, dt=args.dt, steps=steps, save_every=k,
                       summary_only=args.summary_only, chunk_size=chunk,
                       integrator=args.integrator, progress=bar)
        jax.block_until_ready(r.positions)
    if bar is not None:
        bar.close()
    reached = np.asarray(r.reached)
    halted = np.zeros(reached.shape, bool) if r.halted is None else np.asarray(r.halted)
    np.savez_compressed(
        out,
        positions=np.asarray(r.positions),
        cells=np.asarray(r.cells),
        reached=reached,
        steps_to_goal=np.asarray(r.steps_to_goal),
        halted=halted,
        dt=np.asarray(args.dt),
        starts=starts,
    )
    lost = int((np.asarray(r.cells)[:, 0] < 0).sum())
    if lost:
        print(f"warning: {lost} start(s) lie outside the field's cells and cannot move")
    if halted.any():
        print(f"warning: {int(halted.sum())} trajectory(ies) halted short of the goal: no step kept "
              "their chord in the free space (Rollout.halted)")
    rate = f"{reached.mean():.3f} ({int(reached.sum())}/{len(reached)} reached)"
    print(f"success rate {rate}; wrote {out}")
    return 0


def _cmd_plot(args) -> int:
    import jax
    import jaxfield as jf
    from jaxfield.plot import figure, save_figure

    out = _parent_ok(args.out)
    field = _shared(args, jf.load_field(args.field), 0, 0)  # a grid and a few curves
    r = None
    if args.rollout_file is not None:
        try:
            with np.load(args.rollout_file, allow_pickle=False) as z:
                r = argparse.Namespace(positions=z["positions"], reached=z["reached"])
        except FileNotFoundError:
            raise
        except (OSError, ValueError, KeyError, EOFError) as e:
            raise ValueError(f"{args.rollout_file}: not a rollout file ({_one_line(e)})") from None
    elif args.trajectories > 0:
        starts = _random_starts(field, args.trajectories, np.random.default_rng(args.seed))
        steps = _auto_steps(field, args.dt)
        with _stage(f"rolling out {len(starts)} trajectories"):
            r = jf.rollout(field, starts, dt=args.dt, steps=steps)
            jax.block_until_ready(r.positions)
    with _stage(f"drawing {out}"):
        fig = figure(field, r, title=args.title or Path(args.field).name)
        save_figure(fig, out, dpi=args.dpi)
    return 0


def _cmd_tune(args) -> int:
    import jax
    import jaxfield as jf
    from jaxfield.plot import compare_figure, save_figure

    out = _parent_ok(args.out)
    if Path(args.map).suffix.lower() == ".npz":
        field = jf.load_field(args.map)
    else:
        with _stage(f"loading {args.map}"):
            env = jf.load_environment(args.map)
        if env.goal is None:
            raise jf.GoalError(f"{args.map} has no goal feature")
        with _stage(f"building the field (method {args.method})"):
            field = jf.build_field(env, method=args.method)
    if field.dim != 2:
        raise ValueError(f"jaxfield tune draws 2-D maps; this field is {field.dim}-D "
                         "(use jaxfield.tune from Python)")
    rng = np.random.default_rng(args.seed)
    train = _random_starts(field, args.train, rng)
    test = _random_starts(field, args.test, rng)
    loss = args.loss if "=" not in args.loss else {
        k: float(w) for k, w in (part.split("=") for part in args.loss.split(","))}
    print(f"tuning for {args.loss}: {args.steps} Adam steps (lr {args.lr:g}) on {len(train)} "
          f"starts; the first step compiles")
    t0 = time.perf_counter()
    tuned, hist = jf.tune(field, train, loss=loss, steps=args.steps,
                          learning_rate=args.lr, horizon=args.horizon,
                          progress=True, key=jax.random.PRNGKey(args.seed))
    seconds = time.perf_counter() - t0
    with _stage("certifying the tuned field"):
        cert = jf.certify(tuned)
    with _stage(f"rolling out {len(test)} held-out starts on both fields"):
        steps = _auto_steps(field, args.dt)
        rb = jf.rollout(field, test, dt=args.dt, steps=steps)
        ra = jf.rollout(tuned, test, dt=args.dt, steps=steps)
        mb, ma = jf.losses.metrics(rb, field), jf.losses.metrics(ra, tuned)
    rows = {}
    for k in ("bending", "curvature", "path_length", "time_to_goal", "control_effort"):
        b, a = float(np.mean(mb[k])), float(np.mean(ma[k]))
        rows[k] = dict(default=b, tuned=a, change=(a - b) / b if b else 0.0)
        print(f"{k:15s} {b:10.4g} -> {a:10.4g}  ({100 * rows[k]['change']:+.1f}%)")
    success = dict(default=float(np.mean(mb["reached"])), tuned=float(np.mean(ma["reached"])))
    print(f"reached         {100 * success['default']:.1f}% -> {100 * success['tuned']:.1f}%")
    print(f"certified       {cert.ok} (min margin {cert.min_margin:.3g})")
    with _stage(f"writing {out}"):
        jf.save_field(tuned, out)
    fig_path = out.with_suffix(".png")
    with _stage(f"drawing {fig_path}"):
        cap = (f"bending {rows['bending']['default']:.2f} rad", f"bending {rows['bending']['tuned']:.2f} rad")
        fig = compare_figure(field, tuned, (rb, ra), stats=cap,
                             title=f"{Path(args.map).name}: tuned for {args.loss}")
        save_figure(fig, fig_path, dpi=args.dpi)
    summary = dict(map=str(args.map), loss=args.loss, steps=args.steps, lr=args.lr,
                   train=len(train), test=len(test), horizon=hist.horizon, dt_train=hist.dt,
                   tune_seconds=seconds, loss_history=[float(v) for v in hist.loss],
                   best_step=hist.best_step, metrics=rows, reached=success,
                   certified=bool(cert.ok), min_margin=float(cert.min_margin))
    out.with_suffix(".json").write_text(json.dumps(summary, indent=2))
    print(f"wrote        {out}, {fig_path}, {out.with_suffix('.json')}")
    return 0 if cert.ok else 1


def _cmd_nonholonomic(args) -> int:
    """`jaxfield nonholonomic growth`: the flag of a model at a configuration (JSON)."""
    from jaxfield import nonholonomic as nh

    models = {"trailers": lambda: nh.car_with_trailers(args.n), "unicycle": nh.unicycle,
              "car": nh.car, "chained": lambda: nh.chained_form(args.n),
              "brockett": nh.brockett, "r3": nh.r3_example}
    sys_ = models[args.model]()
    q = np.zeros(sys_.dim) if args.q is None else np.asarray(args.q, dtype=float)
    if q.shape != (sys_.dim,):
        raise ValueError(f"--q needs {sys_.dim} numbers for model {args.model}, got {q.size}")
    t0 = time.perf_counter()
    f = nh.flag(sys_, q, max_length=args.max_length)
    out = {"model": args.model, "q": q.tolist(), "growth_vector": list(f.growth),
           "degree_of_nonholonomy": len(f.growth) if f.full else None, "chow": f.full,
           "beta": list(f.weights), "regular": nh.is_regular(sys_, q),
           "smallest_kept": list(f.kept_min), "largest_dropped": list(f.dropped_max),
           "adapted_basis": [nh.tree_str(t, sys_.names) for t in f.basis],
           "seconds": time.perf_counter() - t0}
    if args.model == "trailers":
        out["jean_beta"] = list(nh.jean_beta(q))
    print(json.dumps(out, indent=1))
    return 0


# --------------------------------------------------------------------------------------
# the parser
# --------------------------------------------------------------------------------------


class _Parser(argparse.ArgumentParser):
    """argparse, but a usage error is ONE line on stderr (exit status 2)."""

    def error(self, message):  # noqa: D102 - argparse's hook
        print(f"{_PROG}: error: {message} (see `{self.prog} --help`)", file=sys.stderr)
        raise SystemExit(2)


def _positive_float(text: str) -> float:
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (math.isfinite(x) and x > 0):
        raise argparse.ArgumentTypeError(f"must be a positive finite number, got {text}")
    return x


def _count(minimum: int):
    def parse(text: str) -> int:
        try:
            n = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
        if n < minimum:
            raise argparse.ArgumentTypeError(f"must be >= {minimum}, got {n}")
        return n

    return parse


def _parser() -> argparse.ArgumentParser:
    p = _Parser(
        prog=_PROG,
        description="Smooth collision-free feedback vector fields over cell decompositions "
        "of polygonal maps (JAX).",
        epilog="Run `jaxfield COMMAND --help` for the options of a command.",
    )
    p.add_argument("--no-cache", action="store_true",
                   help="do not use JAX's persistent compilation cache (default: on, in "
                   "$JAXFIELD_CACHE_DIR or ~/.cache/jaxfield/jax; JAXFIELD_NO_CACHE=1 also "
                   "turns it off)")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")

    d = sub.add_parser(
        "demo",
        help="build, roll out, check and plot the packaged office map",
        description="On the packaged office map: build the field, roll out random "
        "trajectories, check every point against the map with shapely, measure the "
        "evaluation throughput, write DIR/field.png and DIR/summary.json. Exits with "
        "status 1 if any trajectory collides or fails to reach the goal.",
    )
    d.add_argument("--out", default="jaxfield-demo", help="output folder (default ./jaxfield-demo)")
    d.add_argument("--trajectories", type=_count(0), default=300,
                   help="random starts (default 300)")
    d.add_argument("--steps", type=_count(1), default=None,
                   help="RK4 steps (default: from the plan)")
    d.add_argument("--dt", type=_positive_float, default=0.02, help="step size (default 0.02)")
    d.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    d.add_argument("--quick", action="store_true", help="time 10^5 points instead of 10^6")
    d.add_argument("--dpi", type=_count(10), default=110, help="figure resolution (default 110)")
    d.set_defaults(func=_cmd_demo)

    b = sub.add_parser("build", help="build a field from a map (GeoJSON, WKT, ROS .yaml, "
                       "MovingAI .map) and save it (.npz)")
    b.add_argument("env", metavar="MAP",
                   help="map file (.geojson, .json, .wkt, ROS map_server .yaml or MovingAI .map)")
    b.add_argument("--goal", type=float, nargs=2, metavar=("X", "Y"),
                   help="goal (default: the map's)")
    b.add_argument("--radius", type=float, default=0.0, help="robot radius: inflate the obstacles")
    b.add_argument("--simplify", type=float, default=0.0, metavar="M",
                   help="grid maps: simplify the outline by M metres, only shrinking the free "
                        "space (default 0: exact cell edges)")
    b.add_argument("--resolution", type=_positive_float, default=None, metavar="R",
                   help="MovingAI .map: metres per cell (default 1)")
    b.add_argument("--method", choices=("convex", "triangles", "trapezoids"), default="convex")
    b.add_argument("--plan", choices=("auto", "geodesic", "dijkstra", "bfs"), default="auto",
                   help="auto (default): geodesic in 2-D (near-shortest paths), dijkstra otherwise")
    b.add_argument("--out", required=True, help="field file to write (.npz)")
    b.set_defaults(func=_cmd_build)

    e = sub.add_parser("eval", help="evaluate a saved field at points (.npy, .csv or .txt)")
    e.add_argument("field", help="field file (.npz from `jaxfield build`)")
    e.add_argument("points", help="(N, 2) points: .npy, or .csv/.txt read with np.loadtxt")
    e.add_argument("--out", required=True, help="vectors to write: .npy (or .csv/.txt)")
    e.set_defaults(func=_cmd_eval)

    r = sub.add_parser("rollout", help="integrate trajectories of a saved field")
    r.add_argument("field", help="field file (.npz from `jaxfield build`)")
    g = r.add_mutually_exclusive_group()
    g.add_argument("--starts", type=_count(1), default=None, metavar="N",
                   help="N random starts in the free space connected to the goal (default 100)")
    g.add_argument("--starts-file", metavar="F", help="(N, 2) starts: .npy, .csv or .txt")
    r.add_argument("--dt", type=_positive_float, default=0.02, help="step size (default 0.02)")
    r.add_argument("--steps", type=_count(1), default=None,
                   help="RK4 steps (default: from the plan)")
    r.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    r.add_argument("--save-every", type=_count(1), default=1, metavar="K",
                   help="keep every K-th state (default 1; --steps is rounded up to a multiple)")
    r.add_argument("--summary-only", action="store_true",
                   help="keep only the start and final state of each trajectory (O(N) memory)")
    r.add_argument("--chunk-size", type=_count(1), default=None, metavar="M",
                   help="integrate M trajectories at a time (default: all; with --progress "
                        "about 20 chunks of at least 1024)")
    r.add_argument("--integrator", choices=("rk4", "heun", "euler"), default="rk4",
                   help="fixed-step integrator (default rk4)")
    r.add_argument("--progress", action="store_true",
                   help="show a progress bar on stderr (one tick per chunk of trajectories)")
    r.add_argument("--out", required=True,
                   help="trajectories to write (.npz: positions, cells, reached, steps_to_goal, "
                        "halted)")
    r.set_defaults(func=_cmd_rollout)

    q = sub.add_parser("plot", help="draw a saved field (cells, trajectories, streamlines)")
    q.add_argument("field", help="field file (.npz from `jaxfield build`)")
    q.add_argument("--out", required=True, help="image to write (.png, .pdf, .svg)")
    h = q.add_mutually_exclusive_group()
    h.add_argument("--trajectories", type=_count(0), default=50,
                   help="random trajectories (default 50)")
    h.add_argument("--rollout-file", metavar="F",
                   help="draw the trajectories of `jaxfield rollout`")
    q.add_argument("--dt", type=_positive_float, default=0.02, help="step size (default 0.02)")
    q.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    q.add_argument("--title", default=None, help="figure title (default: the file name)")
    q.add_argument("--dpi", type=_count(10), default=110, help="resolution (default 110)")
    q.set_defaults(func=_cmd_plot)

    t = sub.add_parser(
        "tune", help="tune a field for path quality (certified), with before/after figures",
        description="Build the field of MAP (or load a saved field), tune its attractors and "
        "face vectors with Adam for LOSS on random training starts, keeping every iterate "
        "admissible; report default vs tuned on held-out starts; write the tuned field "
        "(OUT), OUT.png (before/after) and OUT.json. Exits with status 1 if the tuned "
        "field does not certify.")
    t.add_argument("map", metavar="MAP", help="map (.geojson, .json, .wkt) or field (.npz)")
    t.add_argument("--loss", default="bending",
                   help="bending (default), length, curvature, time_to_goal, clearance, "
                        "control_effort, or weights like bending=1,length=0.1")
    t.add_argument("--steps", type=_count(0), default=200, help="Adam steps (default 200)")
    t.add_argument("--lr", type=_positive_float, default=0.1, help="Adam step size (default 0.1)")
    t.add_argument("--train", type=_count(1), default=256, help="training starts (default 256)")
    t.add_argument("--test", type=_count(1), default=200, help="held-out starts (default 200)")
    t.add_argument("--horizon", type=_count(2), default=400,
                   help="integration steps of the training rollouts (default 400)")
    t.add_argument("--method", choices=("convex", "triangles", "trapezoids"), default="convex")
    t.add_argument("--dt", type=_positive_float, default=0.02,
                   help="step size of the held-out rollouts (default 0.02)")
    t.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    t.add_argument("--dpi", type=_count(10), default=110, help="figure resolution (default 110)")
    t.add_argument("--out", required=True, help="tuned field to write (.npz)")
    t.set_defaults(func=_cmd_tune)

    nh_ = sub.add_parser("nonholonomic", help="flag / degree of nonholonomy of a model (JSON)")
    nh_.add_argument("what", choices=("growth",), help="what to compute")
    nh_.add_argument("--model", choices=("trailers", "unicycle", "car", "chained", "brockett",
                                         "r3"), default="trailers")
    nh_.add_argument("--n", type=int, default=2, help="trailers / chained-form dimension")
    nh_.add_argument("--q", type=float, nargs="+", default=None, help="configuration")
    nh_.add_argument("--max-length", type=int, default=None, help="longest bracket")
    nh_.set_defaults(func=_cmd_nonholonomic)
    return p


def main(argv=None) -> int:
    """Run the `jaxfield` command with `argv` (default `sys.argv[1:]`); returns the exit status."""
    parser = _parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:  # --help (0) or a usage error (2): argparse has printed it
        return e.code if isinstance(e.code, int) else 2
    if args.command is None:
        print(
            f"{_PROG}: error: no command given (one of demo, build, eval, rollout, plot, tune; "
            f"see `{_PROG} --help`)",
            file=sys.stderr,
        )
        return 2
    import matplotlib

    matplotlib.use("Agg")  # the command line never needs a display
    from jaxfield._cache import compilation_cache
    from jaxfield._errors import JaxfieldError

    def one_line_warning(message, category, filename, lineno, file=None, line=None):
        print(f"{_PROG}: warning: {_one_line(message)}", file=sys.stderr)

    try:
        # JAX's persistent compilation cache, around the command only: a later
        # process running the same command on the same field loads the compiled
        # programs instead of compiling them again
        with warnings.catch_warnings(), compilation_cache(disable=args.no_cache) as cache:
            warnings.showwarning = one_line_warning
            args.cache_dir = cache
            return args.func(args)
    except (JaxfieldError, ValueError, OSError) as e:
        print(f"{_PROG}: error: {_one_line(e)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{_PROG}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
