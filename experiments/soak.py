"""Soak: 10^6 trajectories in chunks through `rollout(..., chunk_size=...)`, with
the process's memory measured after every chunk and every chunk's results checked.

Prints ONE JSON object (progress on stderr). The field of the 400-obstacle clutter
map (`tests/maps.py`), N uniform starts in the free space (default 10^6), RK4 with
safe stepping, `summary_only=True` (start and final state per trajectory: O(N)
output). After each chunk the progress callback reads the resident set size
(`/proc/self/status` VmRSS) so a leak would show as growth from chunk to chunk;
then every chunk is checked: every trajectory reached the goal (or is reported),
every final state is in the free space and within `goal_tol` of the goal, and
`steps_to_goal` is in range. A second pass over one chunk keeps every saved state
and checks every chord between them with shapely.

    python experiments/soak.py                      # ~10-20 min on 2 cores
    python experiments/soak.py --n 100000 --chunk 20000
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path[:0] = [ROOT, os.path.join(ROOT, "tests")]

import numpy as np  # noqa: E402
import shapely  # noqa: E402
import jax  # noqa: E402

import jaxfield as jf  # noqa: E402
import maps as test_maps  # noqa: E402


def rss_mb() -> float:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=1_000_000)
    ap.add_argument("--chunk", type=int, default=50_000)
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--dt", type=float, default=0.02)
    args = ap.parse_args(argv)
    env = test_maps.random_clutter(0, n_obstacles=400)
    field = jf.build_field(env)
    starts = test_maps.sample_free(env, args.n, seed=11)
    tol = 0.25 * float(field.geometry.goal_radius)
    rss = []
    t0 = time.perf_counter()

    def progress(done, total):
        rss.append(dict(done=done, rss_mb=rss_mb(), seconds=time.perf_counter() - t0))
        print(f"{done}/{total} rss {rss[-1]['rss_mb']:.0f} MB", file=sys.stderr, flush=True)

    r = jf.rollout(field, starts, dt=args.dt, steps=args.steps, summary_only=True,
                   chunk_size=args.chunk, progress=progress)
    jax.block_until_ready(r.reached)
    wall = time.perf_counter() - t0
    reached = np.asarray(r.reached)
    final = np.asarray(r.positions, np.float64)[:, -1]
    hit = np.asarray(r.steps_to_goal)
    chunks = []
    for k, lo in enumerate(range(0, args.n, args.chunk)):
        sl = slice(lo, lo + args.chunk)
        fin = final[sl]
        inside = shapely.intersects_xy(env.free, fin[:, 0], fin[:, 1])
        near = np.linalg.norm(fin - np.asarray(field.goal), axis=1) <= tol * (1 + 1e-5)
        # a start already within goal_tol of the goal has arrived at step 0
        at_goal = np.linalg.norm(starts[sl] - np.asarray(field.goal), axis=1) <= tol
        ok_hit = np.where(at_goal, hit[sl] == 0, (hit[sl] >= 1) & (hit[sl] <= args.steps))
        chunks.append(dict(chunk=k, n=int(len(fin)), reached=int(reached[sl].sum()),
                           final_outside=int((~inside).sum()),
                           reached_but_not_near_goal=int((reached[sl] & ~near).sum()),
                           bad_steps_to_goal=int((reached[sl] & ~ok_hit).sum()),
                           started_at_goal=int(at_goal.sum())))
    # one chunk again with every saved state: chords checked exactly
    sub = starts[: min(args.chunk, 20_000)]
    full = jf.rollout(field, sub, dt=args.dt, steps=args.steps, save_every=10)
    P = np.asarray(full.positions, np.float64)
    chords_out = int(np.sum(~shapely.covered_by(shapely.linestrings(P), env.free)))
    growth = rss[-1]["rss_mb"] - rss[min(1, len(rss) - 1)]["rss_mb"] if rss else float("nan")
    out = dict(
        n=args.n, chunk=args.chunk, steps=args.steps, dt=args.dt, n_cells=int(field.n_cells),
        wall_s=wall, trajectories_per_s=args.n / wall,
        peak_rss_mb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
        rss_after_chunks_mb=[round(x["rss_mb"], 1) for x in rss],
        rss_growth_after_first_chunk_mb=growth,
        reached=int(reached.sum()), final_states_outside=sum(c["final_outside"] for c in chunks),
        reached_but_not_near_goal=sum(c["reached_but_not_near_goal"] for c in chunks),
        bad_steps_to_goal=sum(c["bad_steps_to_goal"] for c in chunks),
        started_at_goal=sum(c["started_at_goal"] for c in chunks),
        chunks=chunks,
        chord_pass=dict(n=int(len(sub)), save_every=10, chords_outside=chords_out,
                        reached=int(np.asarray(full.reached).sum()),
                        shortened=int(np.asarray(full.shortened).sum())),
        device=str(jax.devices()[0]),
    )
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
