"""Every figure the docs quote, regenerated from the committed JSON artifacts.

The Markdown files (`README.md`, `experiments/README.md`, `docs/*.md`) mark each
quoted figure as a region

    <!-- fig:NAME -->text<!-- /fig -->

and `FIGURES[NAME]` below computes that text from the artifacts
(`docs/img/summary.json`, `experiments/results/*.json`, `experiments/peers.json`,
...). A region that holds a table or several lines is written with blank lines
around its text, so Markdown still sees the table.

    python experiments/refresh_figures.py            # rewrite every region
    python experiments/refresh_figures.py --check    # exit 1 if a region differs
    python experiments/refresh_figures.py --list     # the figures and their artifacts

`--check` also fails on a region naming an unknown figure, an artifact that is
missing or lacks a key, and an unterminated region. It imports nothing of
jaxfield (only json and re), so it runs in a fraction of a second
(`tests/test_figures.py` runs it on every test run).

After re-running a benchmark, run this script and commit the artifact and the
docs together.
"""

from __future__ import annotations

import argparse
import difflib
import json
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: the Markdown files whose regions are refreshed (relative to the root)
DOCS = ("README.md", "experiments/README.md", "docs/*.md")

REGION = re.compile(r"<!-- fig:(?P<name>[A-Za-z0-9_.-]+) -->(?P<body>.*?)<!-- /fig -->", re.S)
OPEN = re.compile(r"<!-- fig:([A-Za-z0-9_.-]+) -->")


class FigureError(Exception):
    """A region or an artifact that cannot be refreshed."""


class Artifacts:
    """JSON artifacts read once each, relative to the repository root."""

    def __init__(self, root: Path):
        self.root, self._cache, self.used = root, {}, {}

    def __call__(self, rel: str):
        if rel not in self._cache:
            path = self.root / rel
            try:
                self._cache[rel] = json.loads(path.read_text())
            except FileNotFoundError:
                raise FigureError(f"missing artifact {rel}") from None
            except json.JSONDecodeError as e:
                raise FigureError(f"{rel} is not valid JSON ({e})") from None
        return self._cache[rel]


FIGURES: dict = {}


def figure(name: str, *artifacts: str):
    """Register `fn(A) -> str` as the text of region `name`; `artifacts` lists what it reads."""

    def deco(fn):
        FIGURES[name] = (artifacts, fn)
        return fn

    return deco


# ------------------------------------------------------------------------ formatting


def mps(x, k=1):
    """points (or steps) per second as M/s with k decimals."""
    return f"{x / 1e6:.{k}f}"


def sec(x):
    """seconds: 3 decimals below 1 s, 2 below 10 s, else 1."""
    return f"{x:.3f}" if x < 1 else f"{x:.2f}" if x < 10 else f"{x:.1f}"


def ms(x):
    """seconds as milliseconds, 3 significant digits (no exponent)."""
    v = 1e3 * x
    return f"{v:.3g}" if v < 1000 else f"{v:.0f}"


def dur(x):
    """a duration with its unit: ms below 1 s, else s (3 significant digits)."""
    return f"{ms(x)} ms" if x < 1 else f"{x:.3g} s"


def span(vals, fmt):
    lo, hi = min(vals), max(vals)
    a, b = fmt(lo), fmt(hi)
    return a if a == b else f"{a}–{b}"


def yes(ok):
    return "**passed**" if ok else "**failed**"


# ------------------------------------------------------------------- the demo (office)

DEMO = "docs/img/summary.json"


@figure("demo-readme", DEMO)
def _demo_readme(A):
    s = A(DEMO)
    parts = ", ".join(f"{k} {sec(v)} s" for k, v in s["build_seconds"].items())
    return (f"{s['cells']} cells built in {sec(s['build_total_seconds'])} s ({parts}: "
            f"the first build in the process pays "
            f"JAX's one-time set-up, warm rebuilds take milliseconds, see "
            f"`experiments/peers.md`); {s['reached']} / {s['trajectories']} "
            f"trajectories ({s['random_starts']} random starts + the map's {s['map_starts']}) "
            f"reach the goal with {s['collisions']} collisions found by shapely over every "
            f"saved point and every trajectory polyline; evaluation with point location "
            f"{mps(s['eval_points_per_second'])} million points/s ({s['eval_points']:,} random "
            f"points in one call, after a warm-up); {s['trajectories']} trajectories in "
            f"{sec(s['rollout_seconds_incl_compile'])} s, compilation included")


@figure("demo-output", DEMO)
def _demo_output(A):
    s = A(DEMO)
    b = s["build_seconds"]
    parts = ", ".join(f"{k} {v:.3f} s" for k, v in b.items())
    slow = s["max_steps_to_goal"]
    return "\n".join([
        "```",
        f"jaxfield demo: office map (20 x 12 m), jax {s['jax_version']} on {s['device']}",
        f"  cells          {s['cells']} cells ({s['unreachable_cells']} unreachable), up to 6 "
        "faces per cell",
        f"  build          {sum(b.values()):.3f} s ({parts})",
        f"  evaluation     {s['eval_points_per_second']:,.0f} points/s ({s['eval_points']:,} "
        f"random points in the bounds, one call after a warm-up; "
        f"{100 * s['eval_outside_fraction']:.1f}% outside)",
        f"  trajectories   {s['trajectories']} ({s['random_starts']} random + {s['map_starts']} "
        f"from the map), dt {s['dt']:g}, {s['steps']} steps, "
        f"{s['rollout_seconds_incl_compile']:.2f} s incl. compile",
        f"  success rate   {s['success_rate']:.3f} ({s['reached']}/{s['trajectories']} reached "
        f"the goal; slowest after {slow} steps = {slow * s['dt']:.1f} s)",
        f"  collisions     {s['collisions']} (shapely: {s['points_checked']:,} points and "
        f"{s['trajectories']} polylines checked against the free space)",
        f"  figure         {s['figure']}",
        "  summary        docs/img/summary.json",
        "```",
    ])


# ---------------------------------------------------------------------- bench_evaluate

EVAL = "experiments/results/bench_evaluate.json"


@figure("evaluate-machine", EVAL)
def _eval_machine(A):
    m = A(EVAL)["machine"]
    return (f"`{m['devices'][0]}`, jax/jaxlib {m['jax_version']}, Python {m['python']}, shapely "
            f"{m['shapely']}, {m['processor']} {m['platform'].split('-')[0]}")


@figure("evaluate-table", EVAL)
def _eval_table(A):
    d = A(EVAL)
    f32, f64 = d["evaluate_float32"], d["evaluate_float64"]
    judged = d["targets"]["judged_on"]["throughput_method"]
    nv = next(iter(f32.values()))["n_vertices"]
    rows = [f"| map ({nv:,} vertices) | cells | F | K0 | known cells | floor (blocked) | ratio | "
            "ratio, paired | floor (one vmap) | ratio | with location | locate alone |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for m, r in f32.items():
        name = f"{m} (targets)" if m == judged else m
        known = mps(r["evaluate_known_cells"]["points_per_s_median"])
        if m == judged:
            known = f"**{known} M/s**"
        else:
            known += " M/s"
        loc = mps(r["evaluate_with_location"]["points_per_s_median"]) + " M/s"
        if m == judged:
            loc = f"**{loc}**"
        rows.append(
            f"| {name} | {r['n_cells']:,} | {r['max_faces']} | {r['grid_candidates_per_bucket']} | "
            f"{known} | {mps(r['floor']['points_per_s_median'])} M/s | "
            f"{r['ratio_full_to_floor']:.2f} | {r['ratio_full_to_floor_interleaved']:.2f} | "
            f"{mps(r['floor_one_vmap']['points_per_s_median'])} "
            f"M/s | {r['ratio_full_to_floor_one_vmap']:.2f} | {loc} | "
            f"{mps(r['locate']['points_per_s_median'])} M/s |")
    for m, r in f64.items():
        rows.append(
            f"| {m}, float64 | {r['n_cells']:,} | {r['max_faces']} | "
            f"{r['grid_candidates_per_bucket']} | "
            f"{mps(r['evaluate_known_cells']['points_per_s_median'])} M/s "
            f"({r['slowdown_vs_float32_known_cells']:.2f}x slower) | "
            f"{mps(r['floor']['points_per_s_median'])} M/s | {r['ratio_full_to_floor']:.2f} | "
            f"{r['ratio_full_to_floor_interleaved']:.2f} | - | - | - | - |")
    return "\n".join(rows)


@figure("evaluate-build", EVAL)
def _eval_build(A):
    b = A(EVAL)["build"]
    sizes = sorted({r["target_vertices"] for r in b})
    nv = [next(r["n_vertices"] for r in b if r["target_vertices"] == t) for t in sizes]
    parts = []
    for m in ("convex", "triangles", "trapezoids"):
        w = [next(r["wall_s"] for r in b if r["target_vertices"] == t and r["method"] == m)
             for t in sizes]
        parts.append(f"{m} " + " / ".join(sec(x) for x in w) + " s")
    return " / ".join(f"{n:,}" for n in nv) + " vertices: " + ", ".join(parts)


@figure("evaluate-targets", EVAL)
def _eval_targets(A):
    t, t4 = A(EVAL)["targets"], A(EVAL)["targets_issue4"]
    t18 = A(EVAL)["targets_issue18"]["ratio_full_to_floor_le_2_0"]
    b, k = t["build_10k_vertices_lt_1s"], t["known_cells_ge_10M_points_per_s"]
    r, loc = t["ratio_full_to_floor_le_1_5"], t["located_ge_3M_points_per_s"]
    return (f"build < 1 s {yes(b['passed'])} ({sec(b['measured_wall_s'])} s); >= 10 / 15 M "
            f"points/s with known cells {yes(k['passed'] and t4['known_cells_ge_15M_points_per_s']['passed'])} "
            f"({mps(k['measured_points_per_s'])} M/s); ratio to floor <= 1.5 / 1.3 "
            f"{yes(r['passed'] and t4['ratio_full_to_floor_le_1_3']['passed'])} "
            f"({r['measured']:.2f} against the blocked floor; "
            f"{t4['ratio_full_to_floor_le_1_3']['measured_vs_one_vmap_floor']:.2f} against the "
            f"one-vmap floor); >= 3 / 5 M points/s with location over >= 10,000 cells "
            f"{yes(loc['passed'] and t4['located_ge_5M_points_per_s']['passed'])} "
            f"({mps(loc['measured_points_per_s'])} M/s); issue 18, ratio to the blocked floor "
            f"<= 2.0 in paired timings {yes(t18['passed'])} ({t18['measured']:.2f}; per "
            "decomposition " + ", ".join(f"{m} {v:.2f}" for m, v in t18["per_method"].items())
            + f"; float64 {t18['float64']:.2f})")


@figure("scale-blocked", EVAL)
def _scale_blocked(A):
    d = A(EVAL)
    tri = d["evaluate_float32"]["triangles"]
    floors = [r["floor"]["points_per_s_median"] for r in d["evaluate_float32"].values()]
    ratios = [r["ratio_full_to_floor_interleaved"] for r in d["evaluate_float32"].values()]
    return (f"On the {tri['n_vertices']:,}-vertex triangle map ({tri['n_cells']:,} cells, "
            f"{d['n_points']:,} points, float32, `experiments/results/bench_evaluate.json`) "
            f"known-cell evaluation runs at "
            f"{mps(tri['evaluate_known_cells']['points_per_s_median'])} M points/s (~9 before "
            f"blocking), location alone at {mps(tri['locate']['points_per_s_median'])} M points/s "
            f"(~6 before), location + evaluation at "
            f"{mps(tri['evaluate_with_location']['points_per_s_median'])} M points/s; results "
            f"equal the single `vmap` to rounding (1.8e-7). The same blocking speeds up the bare "
            f"\"floor\" (gather each point's hyperplanes, min of the affine distances) ~3x, to "
            f"{span(floors, mps)} M points/s over the three decompositions, so the kernel is "
            f"{span(ratios, lambda x: f'{x:.1f}')}x that floor (paired timings)")


# --------------------------------------------------------------------- bench_rollout

ROLL = "experiments/results/bench_rollout.json"


@figure("rollout-table", ROLL)
def _rollout_table(A):
    d = A(ROLL)
    r, dv, t = d["rollout"], d["devices"], d["targets"]
    one, two = dv["runs"]["1"], dv["runs"]["2"]
    sp = dv["speedup_2_over_1"]
    rows = ["| what | measured | target |", "|---|---|---|",
            f"| {r['n_trajectories']:,} trajectories x {r['steps']} {r['integrator'].upper()} "
            f"steps, `summary_only`, chunks of {r['chunk_size']:,} | **{r['wall_s']:.1f} s** "
            f"(+ {r['compile_s']:.1f} s compile, once: {r['wall_incl_compile_s']:.1f} s in all) | "
            f"< 30 s: {'passed' if t['rollout_1e5_x_500_lt_30s']['passed'] else 'failed'} |",
            f"| steps actually executed (a trajectory stops at the goal; median "
            f"{r['median_steps_run']:.0f} of {r['steps']} run, "
            f"{100 * r['executed_fraction_of_cap']:.0f} % of the cap) | "
            f"**{mps(r['executed_trajectory_steps_per_s'], 2)} M trajectory steps/s** "
            f"({mps(r['capped_trajectory_steps_per_s'], 2)} M/s if every trajectory ran all "
            f"{r['steps']}) | report |",
            f"| peak resident memory of the process | **{r['peak_rss_gb']:.2f} GB** | < 4 GB: "
            f"{'passed' if t['memory_lt_4gb']['passed'] else 'failed'} |",
            f"| success within {r['steps']} steps | {100 * r['success_rate_within_steps']:.0f} % | |",
            f"| 1 vs 2 forced host devices, `evaluate` of 10^6 points with location | "
            f"{mps(one['evaluate_with_location']['points_per_s'], 2)} vs "
            f"{mps(two['evaluate_with_location']['points_per_s'], 2)} M pt/s "
            f"(**{sp['evaluate']:.2f}x**) | report |",
            f"| 1 vs 2 forced host devices, rollout {one['rollout']['n_trajectories']:,} x "
            f"{r['steps']} | {one['rollout']['median_s']:.2f} vs {two['rollout']['median_s']:.2f} s "
            f"(**{sp['rollout']:.1f}x**) | report |"]
    return "\n".join(rows)


@figure("rollout-map", ROLL)
def _rollout_map(A):
    r = A(ROLL)["rollout"]
    return f"`{r['map'].replace(', n_obstacles=', ', ')}` decomposed \"{r['method']}\" ({r['n_cells']} cells, F = {r['max_faces']})"


@figure("scale-devices", ROLL)
def _scale_devices(A):
    d = A(ROLL)["devices"]
    sp = d["speedup_2_over_1"]
    n = d["runs"]["1"]["rollout"]["n_trajectories"]
    steps = A(ROLL)["rollout"]["steps"]
    return (f"`evaluate` of 10^6 points with location {sp['evaluate']:.2f}x, a {n:,} x {steps} "
            f"rollout {sp['rollout']:.1f}x")


# ----------------------------------------------------------------- bench_distributed

DIST = "experiments/results/bench_distributed.json"


@figure("scale-processes", DIST)
def _scale_processes(A):
    d = A(DIST)
    one, two, sp = d["one_process"], d["two_processes"], d["speedup_2_over_1"]
    load = max(one["load_average_1min_before"], two["load_average_1min_before"])
    return (f"a {d['n_trajectories']:,} x {d['steps']} rollout (summaries, chunks of "
            f"{d['chunk_size']:,}) took {sec(two['steady_s'])} s over 2 processes x 1 CPU device "
            f"against {sec(one['steady_s'])} s in 1 process ({sp['steady']:.2f}x), the first "
            f"call (compiling) {sec(two['first_call_s'])} s against {sec(one['first_call_s'])} s, "
            f"with outputs {'identical' if d['identical'] else 'NOT identical'} "
            f"(load average up to {load:.1f} on the 2 cores before the runs)")


# ------------------------------------------------------------------------- bench_peers

PEERS = "experiments/peers.json"


def _ompl(m, planner, checker="raster", limit=None):
    for o in m.get("ompl", []):
        if o["planner"] == planner and o.get("checker", "raster") == checker and (
                limit is None or o["time_limit_s"] == limit):
            return o
    return None


@figure("peers-summary", PEERS)
def _peers_summary(A):
    d = A(PEERS)
    M, q = d["maps"], d["queries"]
    J = {k: m["jaxfield"] for k, m in M.items()}
    rc = {k: _ompl(m, "RRTConnect") for k, m in M.items()}
    lam = {k: m["ompl_checkers"] for k, m in M.items() if m.get("ompl_checkers")}
    fq = {k: m["first_query"] for k, m in M.items() if m.get("first_query")}
    fine = {k: next(s for s in m["fmm"] if s["h"] == 0.02) for k, m in M.items()}
    coarse = {k: next(s for s in m["fmm"] if s["h"] == 0.1) for k, m in M.items()}
    st = {t: {k: _ompl(m, "RRTstar", limit=t) for k, m in M.items()}
          for t in sorted({o["time_limit_s"] for m in M.values() for o in m.get("ompl", [])
                           if o["planner"] == "RRTstar"})}
    b = []
    b.append(
        f"* **Per query, warm** (build + rollout of all {q} queries in one call, / {q}): "
        f"jaxfield {span([j['per_query_amortised_s'] for j in J.values()], ms)} ms against "
        f"OMPL RRTConnect + simplify's median "
        f"{span([o['solve_median_s'] for o in rc.values()], ms)} ms, with "
        f"{span([100 * j['success_rate'] for j in J.values()], lambda x: f'{x:.0f}')} % "
        f"success. **With compile** (the rollout's {span([j['rollout_compile_s'] for j in J.values()], lambda x: f'{x:.1f}')} s "
        f"compilation counted in, a map this process has not compiled for): "
        f"{span([j['per_query_amortised_incl_compile_s'] for j in J.values()], ms)} ms per "
        f"query against RRTConnect's {span([o['per_query_amortised_incl_setup_s'] for o in rc.values()], ms)} ms "
        f"(mean, checker set-up included): ahead on "
        f"{sum(J[k]['per_query_amortised_incl_compile_s'] < rc[k]['per_query_amortised_incl_setup_s'] for k in M)} "
        f"of {len(M)} maps. One query alone (warm): "
        f"{span([j['one_query_warm_s'] for j in J.values()], dur)}.")
    if fq:
        nc = [f["jaxfield_no_cache"]["latency_s"] for f in fq.values()]
        c2 = [f["jaxfield_cache_second_process"]["latency_s"] for f in fq.values()]
        ov = [f["jaxfield_cache_second_process"]["overhead_s"] for f in fq.values()]
        om = [f["ompl"]["latency_s"] for f in fq.values() if "ompl" in f]
        b.append(
            f"* **First query in a fresh process** (build + one query, imports not counted): "
            f"jaxfield {span(nc, sec)} s without the persistent compilation cache, "
            f"{span(c2, sec)} s with it warm (of which {span(ov, sec)} s is still compile-"
            f"related: tracing, lowering, loading); OMPL (checker set-up + RRTConnect) "
            f"{span(om, sec)} s.")
    b.append(
        f"* **Collisions at the exact segments** (0.02 motion-check step): jaxfield "
        f"{span([100 * j['collision_rate'] for j in J.values()], lambda x: f'{x:.0f}')} % of "
        f"the queries; RRTConnect's simplified paths "
        f"{span([100 * o['collision_rate'] for o in rc.values()], lambda x: f'{x:.0f}')} %; "
        + "; ".join(f"RRT* at {t:g} s {span([100 * o['collision_rate'] for o in v.values()], lambda x: f'{x:.0f}')} % "
                    f"(success {span([100 * o['success_rate'] for o in v.values()], lambda x: f'{x:.0f}')} %, "
                    f"length / shortest {span([o['length_ratio_median'] for o in v.values()], lambda x: f'{x:.2f}')})"
                    for t, v in st.items())
        + f". scikit-fmm's descent reaches the goal in "
        f"{span([100 * s['success_rate'] for s in coarse.values()], lambda x: f'{x:.0f}')} % "
        f"(h = 0.1) / {span([100 * s['success_rate'] for s in fine.values()], lambda x: f'{x:.0f}')} % "
        f"(h = 0.02) of the queries. Path length / exact shortest path: jaxfield "
        f"{span([j['length_ratio_median'] for j in J.values()], lambda x: f'{x:.2f}')}, "
        f"RRTConnect {span([o['length_ratio_median'] for o in rc.values()], lambda x: f'{x:.2f}')}.")
    if lam:
        b.append(
            f"* **OMPL's checker**: the exact bitmap checker made RRTConnect "
            f"{span([v['speedup_raster_over_lambda'] for v in lam.values()], lambda x: f'{x:.1f}')}x "
            f"faster than the per-state `shapely.contains_xy` lambda of earlier runs "
            f"(median solve {span([v['lambda_median_s'] for v in lam.values()], ms)} ms over "
            f"the first {_ompl(next(iter(M.values())), 'RRTConnect', 'lambda')['n_queries']} "
            f"queries -> {span([v['raster_median_s'] for v in lam.values()], ms)} ms over "
            f"{'the same' if all(v.get('same_queries') for v in lam.values()) else 'all ' + str(rc[next(iter(M))]['n_queries'])}).")
    j5 = [J[k]["build_s"] * 5 <= fine[k]["precompute_s"] for k in M]
    b.append(
        f"* **Build** (warm, median of 3): {span([j['build_s'] for j in J.values()], ms)} ms; "
        f"scikit-fmm's h = 0.02 precompute, timed the same way: "
        f"{span([s['precompute_s'] for s in fine.values()], ms)} ms; >= 5x faster on "
        f"{sum(j5)} of {len(j5)} maps.")
    ev = [J[k]["eval_points_per_s"] >= fine[k]["eval_points_per_s"] for k in M]
    b.append(
        f"* **Evaluation** with location at uniform points of each map's box: "
        f"{span([j['eval_points_per_s'] for j in J.values()], mps)} M pts/s against scikit-fmm's "
        f"interpolated gradient {span([s['eval_points_per_s'] for s in fine.values()], mps)} M "
        f"pts/s (h = 0.02, warm): ahead on {sum(ev)} of {len(ev)} maps.")
    loc = d.get("location")
    if loc:
        b.append(
            f"* **Location**, {loc['n_points']:,} points over {loc['n_cells']:,} cells: shapely "
            f"STRtree {mps(loc['shapely_strtree_points_per_s'], 2)} M/s, `jaxfield.locate` "
            f"{mps(loc['jaxfield_locate_points_per_s'], 2)} M/s "
            f"({loc['locate_speedup_over_shapely']:.1f}x), locate + evaluate "
            f"{mps(loc['jaxfield_locate_plus_evaluate_points_per_s'], 2)} M/s; known cells "
            f"{mps(loc['known_cells_points_per_s'])} M/s, {loc['ratio_known_to_floor']:.2f}x the "
            f"blocked floor ({mps(loc['floor_points_per_s'])} M/s), "
            f"{loc['ratio_known_to_floor_one_vmap']:.2f}x the one-vmap floor.")
    return "\n".join(b)


@figure("peers-builds", PEERS)
def _peers_builds(A):
    return span([m["jaxfield"]["build_s"] for m in A(PEERS)["maps"].values()], ms) + " ms"


@figure("peers-compile-span", PEERS)
def _peers_compile_span(A):
    return span([m["jaxfield"]["rollout_compile_s"] for m in A(PEERS)["maps"].values()],
                lambda x: f"{x:.1f}") + " s"


# --------------------------------------------------------------------- with_goal

WG = "experiments/results/bench_with_goal.json"


@figure("with-goal-table", WG)
def _with_goal_table(A):
    rows = ["| map | plan | cells | full build | `with_goal` | speedup | goals that cut a goal cell |",
            "|---|---|---|---|---|---|---|"]
    for m in A(WG)["maps"]:
        plan = m["plan"] if m["plan"] == m["plan_method"] else f"{m['plan']} ({m['plan_method']})"
        rows.append(f"| {m['map']} | {plan} | {m['n_cells']:,} | "
                    f"{ms(m['build_median_s'])} ms | {ms(m['with_goal_median_s'])} ms | "
                    f"{m['speedup']:.1f}x | {m['goal_cells_cut']} / {m['goals']} |")
    return "\n".join(rows)


# ------------------------------------------------------------------ corner margin

CM = "experiments/results/corner_margin.json"


@figure("corner-margin-table", CM)
def _corner_margin(A):
    rows = ["| map | `geodesic_margin` | closest pass to the boundary (diagonals) | length / shortest, median (p90) | dt = diagonal / 100: reached, halted, wall |",
            "|---|---|---|---|---|"]
    for name, per in A(CM)["maps"].items():
        for margin, r in per.items():
            fine, coarse = r["dt_diag/400"], r["dt_diag/100"]
            rows.append(f"| {name} | {margin} | {r['clearance']['min']:.1e} | "
                        f"{fine['length_median']:.3f} ({fine['length_p90']:.3f}) | "
                        f"{coarse['success'] * 100:.1f} %, {coarse['halted']}, {sec(coarse['wall_s'])} s |")
    return "\n".join(rows)


# ------------------------------------------------------------ path quality, tune steps

PQ = "experiments/results/path_quality.json"


def _pq_cell(r, peer=False):
    s = f"{r['median']:.3f} / {r['p90']:.3f} / {r['max']:.3f}"
    return s + (f" ({r['reached'] * 100:.0f}%, {r['outside']})" if peer else "")


@figure("path-quality-table", PQ)
def _path_quality(A):
    rows = ["| map | cells (geodesic / paper) | geodesic (default): median / p90 / max | paper "
            "(`plan=\"dijkstra\"`) | scikit-fmm h = 0.02 (reached, outside) | scikit-fmm h = 0.1 | "
            "OMPL RRT* 1 s | build: geodesic / fmm 0.02 |", "|---|---|---|---|---|---|---|---|"]
    for name, m in A(PQ)["maps"].items():
        g, p = m["geodesic"], m["paper"]
        f2, f1 = m["fmm h=0.02"], m["fmm h=0.1"]
        rrt = next(v for k, v in m.items() if k.startswith("ompl"))
        rows.append(f"| {name} | {g['cells']} / {p['cells']} | {_pq_cell(g)} | {_pq_cell(p)} | "
                    f"{_pq_cell(f2, True)} | {_pq_cell(f1, True)} | {_pq_cell(rrt, True)} | "
                    f"{g['build_s']:.2f} s / {f2['precompute_s']:.2f} s |")
    return "\n".join(rows)


TS = "experiments/results/tune_steps.json"


@figure("tune-steps-table", TS)
def _tune_steps(A):
    d = A(TS)
    runs = {(r["map"], r["start"], r["objective"]): r for r in d["runs"]}
    names = {"u_trap": "U-trap"}
    rows = ["| map | start | length: steps to {:g} (median first -> last) | bending: steps to {:g} x "
            "shortest (mean first -> last; shortest's) |".format(d["targets"]["length"],
                                                                d["targets"]["bending"]),
            "|---|---|---|---|"]

    def steps(r):
        k = r["steps_to_target"]
        return f"not in {d['steps']}" if k is None else str(k)

    for (m, start, obj), r in runs.items():
        if obj != "length" or (m, start, "bending") not in runs:
            continue
        b = runs[(m, start, "bending")]
        ln = f"{steps(r)} ({r['curve'][0]['length_median']:.3f} -> {r['curve'][-1]['length_median']:.3f})"
        bs = f"{b['curve'][0]['bending']:.2f} -> {b['curve'][-1]['bending']:.2f}"
        if start == "paper":
            bs += f"; {b['shortest_path_bending']:.2f}"
        rows.append(f"| {names.get(m, m)} | {start} | {ln} | {steps(b)} ({bs}) |")
    return "\n".join(rows)


# ------------------------------------------------------------- with_faces, decompositions

WF = "docs/img/bench_with_faces.json"


@figure("with-faces-table", WF)
def _with_faces(A):
    rows = ["| rooms | cells | with_faces | rebuild | speedup |", "|---|---|---|---|---|"]
    for r in A(WF)["rows"]:
        rows.append(f"| {r['rooms']} | {r['n_cells']:,} | {ms(r['with_faces']['median_s'])} ms | "
                    f"{ms(r['rebuild']['median_s'])} ms | {r['speedup_median']:.1f}x |")
    return "\n".join(rows)


@figure("with-faces-small", WF)
def _with_faces_small(A):
    r = A(WF)["rows"][0]
    return f"{r['speedup_median']:.1f}x"


DE = "docs/img/decomposition_effect.json"


@figure("decomposition-table", DE)
def _decomp_table(A):
    rows = ["| decomposition | cells | mean path | length / straight | mean total turning |",
            "|---|---|---|---|---|"]
    for m, r in A(DE)["methods"].items():
        rows.append(f"| {m} | {r['n_cells']} | {r['mean_path_length']:.2f} | "
                    f"{r['mean_length_over_straight']:.2f} | {r['mean_total_turning_rad']:.1f} rad |")
    return "\n".join(rows)


@figure("decomposition-pairs", DE)
def _decomp_pairs(A):
    p = A(DE)["pairs"].values()
    return (f"{span([100 * x['mean_rel_length_diff'] for x in p], lambda v: f'{v:.0f}')} %, "
            f"mean Hausdorff distance between the two trajectories "
            f"{span([x['mean_hausdorff'] for x in p], lambda v: f'{v:.2f}')}")


@figure("decomposition-sentence", DE)
def _decomp_sentence(A):
    d = A(DE)
    m = d["methods"]
    p = d["pairs"].values()
    lengths = ", ".join(f"{r['mean_path_length']:.2f} ({k}{', ' + str(r['n_cells']) + ' cells' if i == 0 else ', ' + str(r['n_cells'])})"
                        for i, (k, r) in enumerate(m.items()))
    return (f"with the same {d['n_starts']} starts and the default fields, mean path length is "
            f"{lengths}; per start, two decompositions' paths differ in length by "
            f"{span([100 * x['mean_rel_length_diff'] for x in p], lambda v: f'{v:.0f}')} % on "
            f"average and lie {span([x['mean_hausdorff'] for x in p], lambda v: f'{v:.2f}')} apart")


# ------------------------------------------------------------------------------- CAD

CAD = "experiments/results/cad_targets.json"


def _cad_rows(d):
    c, e, r = d["cad"], d["evaluate"], d["rollout"]
    k = c["counts"]
    return c, e, r, k


@figure("cad-targets-table", CAD)
def _cad_targets(A):
    c, e, r, k = _cad_rows(A(CAD))
    return "\n".join([
        "| target | measured | |", "|---|---|---|",
        f"| CAD built in < 10 s | **{c['total_s']:.1f} s** (decompose {c['decompose_s']:.2f} s + "
        f"build_field {c['build_field_s']:.2f} s); {k['critical_values']} critical values, "
        f"{k['cells_2']} 2-cells ({k['free_2']} free), {k['cells_1']} 1-cells ({k['free_1']} free), "
        f"{k['cells_0']} 0-cells, {k['faces']} faces, {c['windows']} exit windows | "
        f"{'passed' if c['target_lt_10s'] else 'failed'} |",
        f"| evaluate >= 1 M points/s | **{mps(e['with_location_points_per_s'], 2)} M/s** with "
        f"location, {mps(e['known_cells_points_per_s'], 2)} M/s with known cells; the polygonal "
        f"field of the same map, same run: {mps(e['polygon_64gon_with_location_points_per_s'], 2)} "
        f"M/s with location (**CAD / polygon = {e['ratio_cad_to_polygon']:.2f}**) | "
        f"{'passed' if e['target_ge_1M'] else 'failed'} |",
        f"| {r['n_starts']} random starts reach the goal, no collision (polynomial signs) | "
        f"**{r['reached']} / {r['n_starts']}**, **{r['collisions']}** of "
        f"{r['saved_states_checked']:,} saved states in an obstacle | "
        f"{'passed' if r['target_met'] else 'failed'} |"])


@figure("cad-comparison-table", CAD)
def _cad_comparison(A):
    c = A(CAD)["comparison"]
    a, p = c["cad"], c["polygon_64gon"]
    n = c["n_paths"]
    return "\n".join([
        "| pipeline | cells | build | reached | path / shortest (median, mean) | collisions "
        "with the true curves |", "|---|---|---|---|---|---|",
        f"| CAD (`jaxfield.cad`) | **{a['cells']}** | {sec(a['build_s'])} s | {a['reached']} / {n} | "
        f"{a['path_over_shortest_median']:.2f}, {a['path_over_shortest_mean']:.2f} | 0 |",
        f"| polygons (64-gons, convex decomposition) | {p['cells']} | {sec(p['build_s'])} s | "
        f"{p['reached']} / {n} | {p['path_over_shortest_median']:.2f}, "
        f"{p['path_over_shortest_mean']:.2f} | {p['collisions_with_true_curves']} |"])


@figure("cad-cells-ratio", CAD)
def _cad_cells_ratio(A):
    c = A(CAD)["comparison"]
    return f"{c['polygon_64gon']['cells'] / c['cad']['cells']:.1f}x"


@figure("cad-doc-table", CAD)
def _cad_doc(A):
    d = A(CAD)
    c, e, r, k = _cad_rows(d)
    cmp = d["comparison"]
    return "\n".join([
        "| | value | target |", "|---|---|---|",
        f"| decompose + build_field | **{c['total_s']:.1f} s** ({c['decompose_s']:.2f} s + "
        f"{c['build_field_s']:.2f} s); {k['free_2']} free 2-cells | < 10 s |",
        f"| evaluate with location (float32) | **{mps(e['with_location_points_per_s'], 2)} M "
        f"points/s** (known cells {mps(e['known_cells_points_per_s'], 2)} M/s); the polygonal "
        f"field of the 64-gon map in the same run: "
        f"{mps(e['polygon_64gon_with_location_points_per_s'], 2)} M/s | >= 1 M points/s: "
        f"{'met' if e['target_ge_1M'] else 'not met'} |",
        f"| {r['n_starts']} random starts reaching the goal | **{r['reached']} / {r['n_starts']}** "
        f"| 100 % |",
        f"| saved states in an obstacle (polynomial signs) | **{r['collisions']}** of "
        f"{r['saved_states_checked']:,} | 0 |",
        f"| cells vs the polygonal pipeline (64-gons) | **{cmp['cad']['cells']}** vs "
        f"{cmp['polygon_64gon']['cells']} | |",
        f"| path length / shortest path, {cmp['n_paths']} starts (median) | "
        f"{cmp['cad']['path_over_shortest_median']:.2f} (polygons: "
        f"{cmp['polygon_64gon']['path_over_shortest_median']:.2f}) | |"])


@figure("cad-decompose-time", CAD)
def _cad_decompose_time(A):
    return f"{sec(A(CAD)['cad']['decompose_s'])} s"


CAD3 = "experiments/results/cad3_example.json"


@figure("cad3-table", CAD3)
def _cad3(A):
    d = A(CAD3)
    k, r, x = d["counts"], d["rollout"], d["crossings"]
    return "\n".join([
        "| | value (seed 0) |", "|---|---|",
        f"| decompose (of which base CAD) + build_field | {d['decompose_s']:.2f} s "
        f"({k['base_seconds']:.2f} s) + {d['build_field_s']:.2f} s |",
        f"| base factors / critical x values / base 2-cells / base 1-cells | "
        f"{k['base_factors']} / {k['critical_values']} / {k['base_cells_2']} / {k['base_cells_1']} |",
        f"| 3-cells / free / faces / cells exiting through a window | {k['cells_3']} / "
        f"{k['free_3']} / {k['faces']} / {d['windows']} |",
        f"| largest base-section fit error | {d['max_base_fit_error']:.1e} |",
        f"| evaluate with location (after compile; blocked rows, see above) | "
        f"{mps(d['evaluate_points_per_s'], 2)} M points/s (0.28-0.47 before blocking) |",
        f"| {r['starts']} random free starts reaching the goal (dt {r['dt']:g}, <= {r['steps']} "
        f"RK4 steps) | **{r['reached']} / {r['starts']}** (median {r['median_steps_to_goal']:.0f} "
        f"steps, max {r['max_steps_to_goal']}) |",
        f"| saved states / chord midpoints in an obstacle (polynomial signs, float64) | "
        f"**{r['collisions_states']}** of {r['states_checked']:,} / "
        f"**{r['collisions_midpoints']}** of {r['chord_midpoints_checked']:,} |",
        f"| cell changes / off the plan / through x-faces / over base sections / through "
        f"windows | {x['cell_changes']} / {x['off_plan']} / {x['through_x_faces']} / "
        f"{x['through_faces_over_base_sections']} / {x['through_windows']} |",
        f"| rollout wall time with compile | {d['rollout_s_with_compile']:.0f} s |",
        f"| path length / straight distance (median) | {r['median_length_over_straight']:.2f} |"])


# ------------------------------------------------------------------------ n-D boxes

ND = "experiments/results/nd_boxes.json"


@figure("nd-boxes-table", ND)
def _nd_boxes(A):
    rows = ["| world | cells | max faces | build (median of 3) | known-cell evaluation | "
            "locate + evaluate | rollouts reached | collisions | certify |",
            "|---|---|---|---|---|---|---|---|---|"]
    for w in A(ND)["worlds"]:
        ro, ce = w["rollout"], w["certify"]
        rows.append(
            f"| {w['d']}-D, {w['n_boxes']} boxes | {w['n_cells']:,} | {w['max_faces']} | "
            f"{w['build_s_median_of_3']:.2f} s | "
            f"{mps(w['evaluate_known_cells']['points_per_s'])} M pts/s | "
            f"{mps(w['evaluate_with_location']['points_per_s'])} M pts/s | "
            f"{ro['reached']} / {ro['starts']} | {ro['trajectories_with_collision']} | "
            f"{'ok' if ce['ok'] else 'FAILED'}, {ce['seconds']:.1f} s |")
    return "\n".join(rows)


# ----------------------------------------------------------------------------- tuning

TUNE = ("experiments/results/tune_quality.json", "experiments/results/tune_quality_b.json",
        "experiments/results/tune_quality_c.json")
_ORDER = dict(objective=("bending", "control_effort", "length"), method=("convex", "triangles"),
              map=("u_trap", "spiral", "maze", "office", "clutter50", "clutter400"))


def _rank(kind, v):
    order = _ORDER[kind]
    return order.index(v) if v in order else len(order)


@figure("tune-table", *TUNE)
def _tune_table(A):
    """Every (map, method, objective) run; a later file's run replaces an earlier one."""
    runs = {}
    for f in TUNE:
        for r in A(f)["runs"]:
            runs[(r["map"], r["method"], r["objective"])] = r
    keys = sorted(runs, key=lambda k: (_rank("objective", k[2]), _rank("method", k[1]),
                                       _rank("map", k[0])))
    rows = ["| map | method | cells | tuned for | total bending, default → tuned | corridor "
            "floor (max possible reduction) | length / shortest, median | control effort | "
            "success | polylines clipping (depth) | iterates certified | non-finite grad. steps "
            "| tune time |", "|" + "---|" * 13]
    for k in keys:
        r = runs[k]
        b, a = r["default"], r["tuned"]
        nf = r.get("steps_with_nonfinite_gradients")
        rows.append(
            f"| {r['map']} | {r['method']} | {r['cells']} | {r['objective']} | "
            f"{b['bending']:.2f} → {a['bending']:.2f} (**{-100 * r['bending_reduction']:+.0f}%**) | "
            f"{r['corridor_bending']:.2f} ({100 * (1 - r['corridor_bending'] / b['bending']):.0f}%) | "
            f"{b['length_over_shortest_median']:.3f} → {a['length_over_shortest_median']:.3f} | "
            f"{b['control_effort']:.1f} → {a['control_effort']:.1f} "
            f"({-100 * r['control_effort_reduction']:+.0f}%) | {100 * a['success']:.0f}% | "
            f"{a['collisions']} ({a['max_chord_clip']:.0e}), {a['states_outside']} states | "
            f"{r['iterates_certified']} / {r['adam_steps'] + 1} {'✓' if a['certified'] else '✗'} | "
            f"{'-' if nf is None else nf} | {r['tune_seconds']:.0f} s |")
    return "\n".join(rows)


# ----------------------------------------------------------------------- wheeled robots

TRACK = "experiments/wheeled_targets_track.json"
APPROX = "experiments/wheeled_targets_approx_replay.json"
_WMAPS = dict(office="office", maze="maze 6 x 6", clutter50="clutter, 50 obstacles")


@figure("wheeled-tracking-table", TRACK)
def _wheeled_tracking(A):
    import math

    rows = ["| map | radius / margin | reached | collisions | min clearance | median time to "
            "goal | wall (incl. compile) |", "|---|---|---|---|---|---|---|"]
    default_align = A(TRACK)["model"]["align"]
    for r in A(TRACK)["tracking"]:
        align = r["model"]["align"]
        note = ("" if abs(align - default_align) < 1e-9
                else f" (align = π/{round(math.pi / align)})")
        rows.append(
            f"| {_WMAPS.get(r['map'], r['map'])} | {r['radius']:.2f} / {r['margin']:.3f}{note} | "
            f"**{100 * r['reached']:.0f} %** | **{r['collisions']}** | {r['min_clearance']:.3f} m | "
            f"{r['median_time_to_goal_s']:.1f} s | {r['seconds_incl_compile']:.0f} s |")
    return "\n".join(rows)


@figure("wheeled-approximation-table", APPROX)
def _wheeled_approx(A):
    rows = ["| map | steering | feasible & collision-free | max side slip | max curvature | "
            "median / max time | median / max cusps |", "|---|---|---|---|---|---|---|"]
    for r in A(APPROX)["approximation"]:
        rs = r["steering"] == "reeds-shepp"
        steer = f"Reeds–Shepp, r_min = {r['r_min']:g}" if rs else r["steering"]
        ok = r["feasible"] - r["collisions"]
        slip = (f"{r['max_lateral_slip_m']:.0e}".replace("e-0", "e-") + " m"
                + ("" if rs else " (sampling)"))
        curv = f"{r['max_curvature']:.4f} (≤ 1/r_min)" if rs else "—"
        rows.append(
            f"| {r['map']} | {steer} | **{ok} / {r['n']}** | {slip} | {curv} | "
            f"**{r['median_seconds']:.1f} s** / {r['max_seconds']:.1f} s | "
            f"{r['median_maneuvers']:g} / {r['max_maneuvers']} |")
    return "\n".join(rows)


@figure("wheeled-replay", APPROX)
def _wheeled_replay(A):
    f = A(APPROX)["feedback_vs_replay"]
    n = f["n"]
    return (f"closed loop {round(f['closed_loop_reached'] * n)} / {n} reached, "
            f"{f['closed_loop_collisions']} collisions; open-loop replay of the nominal inputs "
            f"{round(f['open_loop_reached'] * n)} / {n} reached, {f['open_loop_collisions']} / {n} "
            f"hit an obstacle")


ARM = "experiments/results/nd_arm.json"


@figure("nd-arm", ARM)
def _nd_arm(A):
    d = A(ARM)
    k, r, c = d["decompose"], d["rollout"], d["certify"]
    return (f"{k['kept']:,} of {k['simplices']:,} Delaunay simplices kept (complex "
            f"{k['seconds']:.0f} s: {k['configurations_checked'] / 1e6:.0f} M configurations "
            f"checked by shapely); field {d['build_field_s']:.2f} s; the reachable cells cover "
            f"{100 * d['coverage']['fraction']:.0f} % of sampled free configurations; "
            f"{r['reached']} / {r['starts']} rollouts from collision-free starts in them reach the "
            f"goal, and {r['trajectories_with_collision']} of {r['configurations_checked']:,} "
            f"rollout configurations collide under the exact checker; `certify` "
            f"{'ok' if c['ok'] else 'FAILED'} in {c['seconds']:.1f} s")


# ------------------------------------------------------------------ compilation cache

CACHE = "experiments/results/bench_cache.json"


@figure("cache-table", CACHE)
def _cache_table(A):
    d = A(CACHE)
    labels = dict(cold_no_cache="office, `--no-cache`",
                  first_process="office, cache on (empty: fills it)",
                  second_process="office again (loads from the cache)",
                  unseen_map="a map the cache has not seen (92 cells)",
                  unseen_map_again="that map again")
    rows = ["| fresh process | process wall | rollout line | of which compile | trace / lower / "
            "XLA | cache hits / misses |", "|---|---|---|---|---|---|"]
    for k, r in d["runs"].items():
        rows.append(
            f"| {labels.get(k, k)} | {r['process_wall_s']:.1f} s | {r['rollout_line_s']:.2f} s | "
            f"**{r['compile_s']:.2f} s** | {r['trace_s']:.2f} / {r['lower_s']:.2f} / "
            f"{r['backend_compile_s']:.2f} s | {r['cache_hits']:.0f} / {r['cache_misses']:.0f} |")
    m = d["maps"]
    rows += ["", f"({d['starts']} starts, {d['steps']} steps of dt = {d['dt']:g}; steady rollout "
             f"in a warm process: office ({m['office']['n_cells']} cells) "
             f"{ms(m['office']['steady_s'])} ms, the other map ({m['clutter30']['n_cells']} cells) "
             f"{ms(m['clutter30']['steady_s'])} ms; `experiments/results/bench_cache.json`.)"]
    return "\n".join(rows)


@figure("cache-second", CACHE)
def _cache_second(A):
    r = A(CACHE)["runs"]
    a, b, u = r["cold_no_cache"], r["second_process"], r["unseen_map"]
    return (f"a second `jaxfield rollout` process on the same field spent "
            f"{b['compile_s']:.1f} s on compilation instead of {a['compile_s']:.1f} s "
            f"({b['process_wall_s']:.1f} s in all instead of {a['process_wall_s']:.1f} s); "
            f"XLA's share fell from {a['backend_compile_s']:.1f} s to "
            f"{b['backend_compile_s']:.2f} s, and tracing + lowering "
            f"({b['trace_s'] + b['lower_s']:.1f} s), which the cache does not store, is most of "
            f"what is left. A map the cache has not seen, padded to the sizes the first "
            f"map recorded (`shared_shapes`), found {u['cache_hits']:.0f} of its "
            f"{u['cache_hits'] + u['cache_misses']:.0f} programs there and spent "
            f"{u['compile_s']:.1f} s on compilation (XLA {u['backend_compile_s']:.2f} s)")


SHARED = "experiments/results/bench_shared.json"


@figure("shared-second-map", SHARED)
def _shared_second_map(A):
    d = A(SHARED)
    s, o = d["shared"], d["own_shapes"]
    return (f"the second map's first rollout (16 starts x 400 steps) took "
            f"{sec(s['rollout_first_s'])} s instead of {sec(o['rollout_first_s'])} s "
            f"({d['first_rollout_ratio_own_to_shared']:.0f}x), its first evaluation (300 points) "
            f"{s['evaluate_first_s']:.2g} s instead of {sec(o['evaluate_first_s'])} s; the padded "
            f"field's steady calls cost {sec(s['rollout_steady_s'])} s against "
            f"{sec(o['rollout_steady_s'])} s (rollout) and {ms(s['evaluate_steady_s'])} ms against "
            f"{ms(o['evaluate_steady_s'])} ms (evaluation)")


# ------------------------------------------------------------------------------ engine


def doc_files(root: Path) -> list[Path]:
    out = []
    for pattern in DOCS:
        out += sorted(root.glob(pattern))
    return out


def render(name: str, A: Artifacts) -> str:
    if name not in FIGURES:
        raise FigureError(f"unknown figure {name!r} (known: {', '.join(sorted(FIGURES))})")
    _, fn = FIGURES[name]
    try:
        text = fn(A)
    except (KeyError, IndexError, StopIteration, TypeError) as e:
        raise FigureError(f"figure {name!r}: artifact lacks {e!r}") from None
    return f"\n\n{text}\n\n" if "\n" in text else text


def refresh_text(text: str, A: Artifacts, where: str = "") -> tuple[str, list[str]]:
    """`text` with every region rewritten; and the names found."""
    opens = OPEN.findall(text)
    names = []

    def sub(m):
        names.append(m.group("name"))
        return f"<!-- fig:{m.group('name')} -->{render(m.group('name'), A)}<!-- /fig -->"

    new = REGION.sub(sub, text)
    if len(opens) != len(names) or text.count("<!-- /fig -->") != len(names):
        raise FigureError(f"{where}: unbalanced <!-- fig:... --> / <!-- /fig --> markers")
    return new, names


def run(root: Path, check: bool) -> int:
    A = Artifacts(root)
    bad, seen = [], set()
    for path in doc_files(root):
        rel = path.relative_to(root).as_posix()
        text = path.read_text()
        try:
            new, names = refresh_text(text, A, rel)
        except FigureError as e:
            bad.append(f"{rel}: {e}")
            continue
        seen |= set(names)
        if new != text:
            if check:
                diff = difflib.unified_diff(text.splitlines(), new.splitlines(), rel + " (now)",
                                            rel + " (from the artifacts)", lineterm="", n=0)
                bad.append("\n".join(diff))
            else:
                path.write_text(new)
                print(f"refreshed {rel} ({len(names)} figures)", file=sys.stderr)
    for name in sorted(set(FIGURES) - seen):
        print(f"note: figure {name!r} is quoted nowhere", file=sys.stderr)
    if bad:
        print("\n\n".join(bad), file=sys.stderr)
        if check:
            print(f"\n{len(bad)} file(s) quote figures that differ from their artifacts: run "
                  "python experiments/refresh_figures.py", file=sys.stderr)
        return 1
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--check", action="store_true", help="exit 1 if a quoted figure differs")
    ap.add_argument("--list", action="store_true", help="list the figures and their artifacts")
    ap.add_argument("--root", type=Path, default=ROOT, help="repository root (default: this one)")
    args = ap.parse_args(argv)
    if args.list:
        for name, (arts, _) in sorted(FIGURES.items()):
            print(f"{name}: {', '.join(arts)}")
        return 0
    return run(args.root.resolve(), args.check)


if __name__ == "__main__":
    sys.exit(main())
