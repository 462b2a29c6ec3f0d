"""More than one process: `jax.distributed` for `evaluate` / `locate` / `rollout`,
and a small launcher.

JAX's multi-controller model: the same program runs in every process, and
`jax.distributed.initialize()` connects them, so that `jax.devices()` lists the
devices of every process. `jaxfield.make_mesh()` then spans all of them and the
`mesh=` path of `evaluate`, `locate` and `rollout` splits a batch over the
processes exactly as it splits one over the devices of one machine (the field
replicated, each device running the single-device kernel on its block; no
communication during the computation). `gather` brings a result home to every
process (an all-gather: on CPUs through gloo, JAX's default CPU collectives).

```
python -m jaxfield.distributed -n 2 -- python my_job.py ARGS        # N local processes of a command
python -m jaxfield.distributed -n 2 rollout field.npz --starts 100000 --steps 500 \\
    --summary-only --chunk-size 25000 --out traj.npz                # a rollout job over N processes
python -m jaxfield.distributed -n 2 evaluate field.npz points.npy --out v.npy
srun -n 8 python -m jaxfield.distributed rollout field.npz ...      # on SLURM: one process per task
```

With `-n N` the launcher starts N processes on this machine, each with
`JAX_COORDINATOR_ADDRESS=127.0.0.1:PORT` (a free port), `JAXFIELD_NUM_PROCESSES=N`
and `JAXFIELD_PROCESS_ID=i`, and `JAX_PLATFORMS=cpu` unless the environment sets
`JAX_PLATFORMS` (N local processes would otherwise share one accelerator). It
waits for all of them; when one exits with a failure, or `--timeout` passes, it
stops the others. A process of a rollout / evaluate job that fails exits at once;
in a script of yours, a process that raises first waits minutes at JAX's shutdown
barrier, so give `--timeout` (or end a failing process with `os._exit(1)`).
Without `-n` a job subcommand runs as one process of
a job someone else launched: `initialize()` takes the variables above, or JAX's
cluster auto-detection (SLURM, Open MPI, Kubernetes, Cloud TPU), or, with neither,
runs alone. Only process 0 writes the output and prints the one-line JSON summary.

Host side: the launcher, `initialize` and `gather` are plain Python; the work is
the jitted `evaluate` / `rollout`. See `docs/scale.md` ("Several processes").
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import time

import numpy as np

__all__ = ["initialize", "gather", "launch", "main"]

ENV_NUM_PROCESSES = "JAXFIELD_NUM_PROCESSES"
ENV_PROCESS_ID = "JAXFIELD_PROCESS_ID"
ENV_COORDINATOR = "JAX_COORDINATOR_ADDRESS"   # read by jax.distributed.initialize itself

ENV_NO_CACHE = "JAXFIELD_NO_CACHE"   # read by jaxfield._cache

_alone = False   # an earlier `initialize` found no job to join: this process runs alone


def initialize(coordinator_address: str | None = None, num_processes: int | None = None,
               process_id: int | None = None, **kwargs) -> int:
    """Connect this process to the others of its job; returns the process count.

    Call it first, before any JAX computation (`jax.distributed.initialize`'s rule).
    Arguments not given come from the launcher's variables (`JAX_COORDINATOR_ADDRESS`,
    `JAXFIELD_NUM_PROCESSES`, `JAXFIELD_PROCESS_ID`), then from JAX's cluster
    auto-detection (SLURM, Open MPI, Kubernetes, Cloud TPU). With none of them the
    process runs alone (returns 1, nothing initialised). Later calls return the
    count of the first. `kwargs` go to `jax.distributed.initialize`.

    On CPUs the cross-process collectives (used by `gather`, not by the
    computation) are gloo: JAX's default since 0.4.3x; set here where an older
    JAX leaves them off.
    """
    global _alone
    import jax

    if jax.distributed.is_initialized():
        return jax.process_count()
    if _alone:
        return 1
    env = os.environ
    if num_processes is None and env.get(ENV_NUM_PROCESSES):
        num_processes = int(env[ENV_NUM_PROCESSES])
    if process_id is None and env.get(ENV_PROCESS_ID):
        process_id = int(env[ENV_PROCESS_ID])
    explicit = (coordinator_address, num_processes, process_id) != (None, None, None) or \
        bool(env.get(ENV_COORDINATOR))
    try:
        if jax.config.jax_cpu_collectives_implementation is None:
            jax.config.update("jax_cpu_collectives_implementation", "gloo")
    except AttributeError:  # pragma: no cover - a JAX without the option
        pass
    try:
        jax.distributed.initialize(coordinator_address, num_processes, process_id, **kwargs)
    except ValueError as e:
        # nothing given and no cluster detected: JAX asks for a coordinator
        if explicit or "should be defined" not in str(e):
            raise
        _alone = True
        return 1
    return jax.process_count()


def gather(tree):
    """Every array leaf of `tree` (e.g. a `Rollout`) as NumPy with the whole
    global value, on every process. A leaf split over several processes is
    all-gathered (`jax.experimental.multihost_utils.process_allgather`): every
    process must make the call (SPMD), and each receives the whole array, so keep
    it to results that fit one host (summaries, `summary_only` rollouts)."""
    import jax

    from ._shard import to_host

    return jax.tree_util.tree_map(to_host, tree)


# --------------------------------------------------------------------------------------
# the launcher
# --------------------------------------------------------------------------------------


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def launch(command: list[str], n: int, *, port: int | None = None,
           timeout: float | None = None, stdout=None, stderr=None) -> int:
    """Run `command` as `n` processes of one JAX job on this machine; returns the
    first non-zero exit status (0 if all succeed, 124 on `timeout` seconds).

    Each process gets the coordinator address (127.0.0.1 and `port`, default a free
    one), the process count and its id in the environment (`initialize` reads
    them), and `JAX_PLATFORMS=cpu` unless the environment sets it. The processes
    write to this one's stdout and stderr, or to the given files. When one fails,
    or the time is up, the others are stopped (SIGTERM, then SIGKILL after 5 s)."""
    if n < 1:
        raise ValueError(f"the process count must be >= 1, got {n}")
    if not command:
        raise ValueError("no command to launch")
    port = _free_port() if port is None else port
    procs = []
    for i in range(n):
        env = dict(os.environ)
        env[ENV_COORDINATOR] = f"127.0.0.1:{port}"
        env[ENV_NUM_PROCESSES] = str(n)
        env[ENV_PROCESS_ID] = str(i)
        env.setdefault("JAX_PLATFORMS", "cpu")
        procs.append(subprocess.Popen(command, env=env, stdout=stdout, stderr=stderr))
    deadline = None if timeout is None else time.monotonic() + timeout
    status = 0
    try:
        while any(p.poll() is None for p in procs):
            failed = [p.returncode for p in procs if p.returncode not in (None, 0)]
            if failed:
                status = failed[0]
                break
            if deadline is not None and time.monotonic() > deadline:
                print(f"jaxfield.distributed: timed out after {timeout:g} s; stopping "
                      f"{n} processes", file=stderr if hasattr(stderr, "write") else sys.stderr, flush=True)
                status = 124
                break
            time.sleep(0.05)
    finally:
        _stop(procs)
    if status == 0:
        status = next((p.returncode for p in procs if p.returncode), 0)
    return status


def _stop(procs) -> None:
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
    end = time.monotonic() + 5
    for p in procs:
        try:
            p.wait(timeout=max(0.0, end - time.monotonic()))
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


# --------------------------------------------------------------------------------------
# the jobs: every process runs the same code (SPMD), process 0 writes
# --------------------------------------------------------------------------------------


def _setup():
    """The mesh to split over: every device of every process, or None for one
    process on one device (`initialize` has run)."""
    import jax
    import jaxfield as jf

    mesh = jf.make_mesh() if jax.process_count() > 1 or len(jax.devices()) > 1 else None
    return jax, jf, mesh


def _timed(jax, fn, repeats: int):
    out, secs = None, []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = jax.block_until_ready(fn())
        secs.append(time.perf_counter() - t0)
    return out, secs


def _summary(jax, job: str, n: int, secs, mesh, **extra) -> dict:
    return dict(job=job, processes=jax.process_count(), devices=jax.device_count(),
                mesh=None if mesh is None else int(mesh.size), rows=int(n),
                seconds=[round(s, 4) for s in secs], **extra)


def _job_evaluate(args) -> int:
    from .cli import _load_points, _save_array

    jax, jf, mesh = _setup()
    field = jf.load_field(args.field)
    pts = _load_points(args.points)
    v, secs = _timed(jax, lambda: jf.evaluate(field, pts, mesh=mesh), args.repeats)
    v = np.asarray(gather(v), np.float64)
    if jax.process_index() == 0:
        if args.out:
            _save_array(args.out, v)
        nan = int((~np.all(np.isfinite(v), axis=1)).sum())
        print(json.dumps(_summary(jax, "evaluate", len(pts), secs, mesh, nan_rows=nan,
                                  out=args.out)), flush=True)
    return 0


def _job_rollout(args) -> int:
    from .cli import _auto_steps, _load_points, _random_starts

    jax, jf, mesh = _setup()
    field = jf.load_field(args.field)
    if args.starts_file is not None:
        starts = _load_points(args.starts_file)
    else:   # seeded: the same starts on every process
        starts = _random_starts(field, args.starts, np.random.default_rng(args.seed))
    k = args.save_every
    steps = args.steps if args.steps is not None else _auto_steps(field, args.dt)
    steps = -(-steps // k) * k

    def run():
        return jf.rollout(field, starts, dt=args.dt, steps=steps, save_every=k,
                          summary_only=args.summary_only, chunk_size=args.chunk_size,
                          integrator=args.integrator, mesh=mesh)

    r, secs = _timed(jax, run, args.repeats)
    r = gather(r)
    if jax.process_index() == 0:
        if args.out:
            np.savez_compressed(args.out, positions=r.positions, cells=r.cells,
                                reached=r.reached, steps_to_goal=r.steps_to_goal,
                                dt=np.asarray(args.dt), starts=starts)
        print(json.dumps(_summary(jax, "rollout", len(starts), secs, mesh, steps=steps,
                                  reached=int(np.sum(r.reached)), out=args.out)), flush=True)
    return 0


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m jaxfield.distributed",
        description="Run a JAX job over several processes: N local processes of a "
                    "command (`-n N -- CMD ...`), or a rollout / evaluate job over every "
                    "process of the job (`-n N` here, or one process per task of a "
                    "cluster launcher such as srun).")
    p.add_argument("-n", "--processes", type=int, default=None,
                   help="start this many local processes (default: this process is one "
                        "of a job launched elsewhere)")
    p.add_argument("--port", type=int, default=None, help="coordinator port (default: a free one)")
    p.add_argument("--timeout", type=float, default=None,
                   help="stop every process after this many seconds (exit status 124)")
    p.add_argument("--no-cache", action="store_true",
                   help="no persistent compilation cache (as `jaxfield --no-cache`)")
    sub = p.add_subparsers(dest="job")
    r = sub.add_parser("rollout", help="integrate trajectories, split over every process")
    r.add_argument("field", help="a saved field (.npz)")
    g = r.add_mutually_exclusive_group()
    g.add_argument("--starts", type=int, default=100,
                   help="N seeded random starts in the free space (default 100)")
    g.add_argument("--starts-file", help="(N, 2) starts: .npy, .csv or .txt")
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--dt", type=float, default=0.02)
    r.add_argument("--steps", type=int, default=None,
                   help="default: enough for the longest planned path")
    r.add_argument("--save-every", type=int, default=1)
    r.add_argument("--summary-only", action="store_true")
    r.add_argument("--chunk-size", type=int, default=None)
    r.add_argument("--integrator", default="rk4", choices=("rk4", "heun", "euler"))
    r.add_argument("--repeats", type=int, default=1,
                   help="run it this many times, timing each (the first compiles)")
    r.add_argument("--out", help="write the trajectories (.npz) from process 0")
    r.set_defaults(func=_job_rollout)
    e = sub.add_parser("evaluate", help="evaluate the field at points, split over every process")
    e.add_argument("field", help="a saved field (.npz)")
    e.add_argument("points", help="(N, 2) points: .npy, .csv or .txt")
    e.add_argument("--repeats", type=int, default=1)
    e.add_argument("--out", help="write the (N, 2) vectors (.npy, .csv, .txt) from process 0")
    e.set_defaults(func=_job_evaluate)
    return p


def main(argv=None) -> int:
    """`python -m jaxfield.distributed ...`; returns the exit status."""
    argv = list(sys.argv[1:] if argv is None else argv)
    command = None
    if "--" in argv:   # -n N [--port P] [--timeout T] -- CMD ...
        cut = argv.index("--")
        argv, command = argv[:cut], argv[cut + 1:]
    parser = _parser()
    args = parser.parse_args(argv)
    if command is not None:
        if args.job is not None or args.processes is None or not command:
            parser.error("launch a command as `-n N [--port P] [--timeout T] -- CMD ...`")
        return launch(command, args.processes, port=args.port, timeout=args.timeout)
    if args.job is None:
        parser.error("give a job (rollout, evaluate) or `-n N -- CMD ...`")
    if args.processes is not None:   # start N local processes of this same job
        job = argv[argv.index(args.job):]   # the launcher's options come before the job
        if args.no_cache:
            os.environ[ENV_NO_CACHE] = "1"
        return launch([sys.executable, "-m", "jaxfield.distributed", *job], args.processes,
                      port=args.port, timeout=args.timeout)
    n = initialize()
    from ._cache import compilation_cache

    # one process: JAX's persistent compilation cache, as the `jaxfield` command
    # keeps it. Several: none (a warm cache saved 3 s of 29 on a two-process run
    # here, and JAX's sharing of compiled binaries between processes, which the
    # cache would enable, hung in a gloo collective on CPU)
    try:
        with compilation_cache(disable=args.no_cache or n > 1):
            return args.func(args)
    except BaseException:
        if n == 1:
            raise
        # a process that fails must end now: at a normal exit it would wait for the
        # others at JAX's shutdown barrier (minutes), and they for it in a collective,
        # so the launcher (or srun) could not see the failure and stop the job
        import traceback

        traceback.print_exc()
        sys.stderr.flush()
        sys.stdout.flush()
        os._exit(1)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
