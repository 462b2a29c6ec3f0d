"""The persistent compilation cache of the command line (`jaxfield._cache`)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np

from jaxfield._cache import cache_dir, compilation_cache, enable_compilation_cache

ROOT = Path(__file__).resolve().parents[1]


def test_location_order(monkeypatch, tmp_path):
    monkeypatch.delenv("JAXFIELD_CACHE_DIR", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache_dir() == tmp_path / "xdg" / "jaxfield" / "jax"
    monkeypatch.delenv("XDG_CACHE_HOME")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert cache_dir() == tmp_path / "home" / ".cache" / "jaxfield" / "jax"
    monkeypatch.setenv("JAXFIELD_CACHE_DIR", str(tmp_path / "env"))
    assert cache_dir() == tmp_path / "env"
    assert cache_dir(tmp_path / "arg") == tmp_path / "arg"


def test_opt_out(monkeypatch, tmp_path):
    before = jax.config.jax_compilation_cache_dir
    assert enable_compilation_cache(tmp_path, disable=True) is None
    monkeypatch.setenv("JAXFIELD_NO_CACHE", "1")
    assert enable_compilation_cache(tmp_path) is None
    assert not (tmp_path / "x").exists()
    assert jax.config.jax_compilation_cache_dir == before
    monkeypatch.setenv("JAXFIELD_NO_CACHE", "0")  # "0" means: do not opt out
    with compilation_cache(tmp_path / "x") as d:
        assert d == tmp_path / "x" and d.is_dir()


def test_context_restores_settings(tmp_path):
    keys = ("jax_compilation_cache_dir", "jax_persistent_cache_min_compile_time_secs")
    before = {k: getattr(jax.config, k) for k in keys}
    with compilation_cache(tmp_path / "c") as d:
        assert jax.config.jax_compilation_cache_dir == str(d)
        assert jax.config.jax_persistent_cache_min_compile_time_secs == 0.0
    assert {k: getattr(jax.config, k) for k in keys} == before


CHILD = """
import collections, json, sys
import jax
ev = collections.defaultdict(float)
jax.monitoring.register_event_listener(lambda name, **kw: ev.__setitem__(name, ev[name] + 1))
from jaxfield.cli import main
rc = main(sys.argv[1:])
print("JAX_EVENTS " + json.dumps(ev))
sys.exit(rc)
"""


def _cli(tmp_path, cache, *argv):
    env = dict(os.environ, JAXFIELD_CACHE_DIR=str(cache), JAX_PLATFORMS="cpu",
               PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    env.pop("JAXFIELD_NO_CACHE", None)
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    p = subprocess.run([sys.executable, "-c", CHILD, *argv], env=env, capture_output=True,
                       text=True, cwd=tmp_path, timeout=300)
    assert p.returncode == 0, p.stdout + p.stderr
    return json.loads(p.stdout.strip().splitlines()[-1].removeprefix("JAX_EVENTS "))


def test_second_process_loads_compiled_programs(tmp_path):
    """Two fresh `jaxfield eval` processes on one saved field: the first stores its
    compiled programs, the second finds every one of them in the cache; with
    `--no-cache` nothing is looked up."""
    import jaxfield as jf

    field = jf.build_field(jf.example_environment("office"))
    jf.save_field(field, tmp_path / "f.npz")
    np.save(tmp_path / "p.npy", np.array([[1.0, 3.0], [12.0, 6.0], [5.0, 5.0]]))
    cache = tmp_path / "cache"
    argv = ("eval", "f.npz", "p.npy", "--out", "v.npy")
    off = _cli(tmp_path, cache, "--no-cache", *argv)
    assert off.get("/jax/compilation_cache/cache_hits", 0) == 0
    assert off.get("/jax/compilation_cache/cache_misses", 0) == 0
    assert not cache.exists() or not any(cache.iterdir())
    first = _cli(tmp_path, cache, *argv)
    misses = first.get("/jax/compilation_cache/cache_misses", 0)
    assert misses >= 1 and first.get("/jax/compilation_cache/cache_hits", 0) == 0
    assert len(list(cache.iterdir())) >= 1
    second = _cli(tmp_path, cache, *argv)
    assert second.get("/jax/compilation_cache/cache_misses", 0) == 0
    assert second.get("/jax/compilation_cache/cache_hits", 0) == misses


def test_flag_is_in_help(capsys):
    from jaxfield.cli import main

    assert main(["--help"]) == 0
    assert "--no-cache" in capsys.readouterr().out


def test_padded_field_evaluates_and_rolls_out_the_same(monkeypatch):
    """`pad_field` to larger sizes (what the command line and, for small work, the
    public functions do to share compiled programs between maps) changes no
    vector, cell id or trajectory."""
    import jaxfield as jf
    from jaxfield._field.pack import field_shapes, headroom, pad_field

    monkeypatch.setenv("JAXFIELD_SHARED_SHAPES", "0")  # the field as packed, unpadded

    field = jf.build_field(jf.example_environment("office"))
    big = pad_field(field, headroom(field_shapes(field)))
    assert field_shapes(big) == headroom(field_shapes(field))
    rng = np.random.default_rng(0)
    lo, hi = np.asarray(field.info.complex.bounds)
    pts = rng.uniform(lo - 0.5, hi + 0.5, (4000, 2))
    np.testing.assert_array_equal(np.asarray(jf.locate(big, pts)), np.asarray(jf.locate(field, pts)))
    np.testing.assert_allclose(np.asarray(jf.evaluate(big, pts)), np.asarray(jf.evaluate(field, pts)),
                               atol=1e-6, equal_nan=True)
    starts = pts[np.asarray(jf.locate(field, pts)) >= 0][:16]
    kw = dict(dt=0.05, steps=400, integrator="euler")  # the smallest program to compile
    r0 = jf.rollout(field, starts, **kw)
    r1 = jf.rollout(big, starts, **kw)
    np.testing.assert_array_equal(np.asarray(r1.reached), np.asarray(r0.reached))
    np.testing.assert_allclose(np.asarray(r1.positions), np.asarray(r0.positions), atol=1e-5)


def test_shared_shapes_reuses_recorded_sizes(tmp_path):
    """The first field records its sizes with headroom; a map of up to twice the
    cells is padded to the same sizes; a much smaller map (more than 4x padding)
    and a field that does not fit get their own record; no directory, no padding."""
    import jaxfield as jf
    from maps import random_clutter, u_trap

    from jaxfield._field.pack import SHAPES_FILE, field_shapes, headroom, shared_shapes

    office = jf.build_field(jf.example_environment("office"))
    clutter = jf.build_field(random_clutter(1, n_obstacles=30))
    small = jf.build_field(u_trap())
    assert shared_shapes(office, None) is office
    a = shared_shapes(office, tmp_path)
    assert field_shapes(a) == headroom(field_shapes(office))
    b = shared_shapes(clutter, tmp_path)
    assert field_shapes(clutter)["cells"] > field_shapes(office)["cells"] // 2
    assert field_shapes(b) == field_shapes(a)
    assert len(json.loads((tmp_path / SHAPES_FILE).read_text())) == 1
    c = shared_shapes(small, tmp_path)
    assert field_shapes(c) == headroom(field_shapes(small))
    assert len(json.loads((tmp_path / SHAPES_FILE).read_text())) == 2
    (tmp_path / SHAPES_FILE).write_text("not json")  # a damaged file: start again
    assert field_shapes(shared_shapes(office, tmp_path)) == headroom(field_shapes(office))


def test_unseen_map_of_similar_size_loads_compiled_programs(tmp_path):
    """`jaxfield eval` on the office map, then in a fresh process on another map
    (more cells, more faces per cell): the second compiles nothing XLA already
    compiled for the first (it is padded to the first's recorded sizes)."""
    import jaxfield as jf
    from maps import random_clutter

    jf.save_field(jf.build_field(jf.example_environment("office")), tmp_path / "a.npz")
    jf.save_field(jf.build_field(random_clutter(1, n_obstacles=30)), tmp_path / "b.npz")
    np.save(tmp_path / "p.npy", np.array([[1.0, 3.0], [12.0, 6.0], [5.0, 5.0]]))
    cache = tmp_path / "cache"
    first = _cli(tmp_path, cache, "eval", "a.npz", "p.npy", "--out", "v.npy")
    misses = first.get("/jax/compilation_cache/cache_misses", 0)
    assert misses >= 1
    other = _cli(tmp_path, cache, "eval", "b.npz", "p.npy", "--out", "w.npy")
    assert other.get("/jax/compilation_cache/cache_misses", 0) == 0
    assert other.get("/jax/compilation_cache/cache_hits", 0) == misses


def test_command_line_pads_only_small_work(tmp_path):
    """Padding slows each step (extra face slots and candidates), so the command line
    pads a field only for work that is small next to a compile."""
    import argparse

    import jaxfield as jf
    from jaxfield.cli import SHARE_STEPS, _shared
    from jaxfield._field.pack import field_shapes

    field = jf.build_field(jf.example_environment("office"))
    args = argparse.Namespace(cache_dir=tmp_path)
    assert field_shapes(_shared(args, field, SHARE_STEPS, SHARE_STEPS)) != field_shapes(field)
    assert _shared(args, field, SHARE_STEPS + 1, SHARE_STEPS) is field
    assert _shared(argparse.Namespace(cache_dir=None), field, 1, SHARE_STEPS) is field


def test_public_functions_share_padded_sizes_within_a_process(monkeypatch):
    """Small work on a second map of similar size runs the programs compiled for
    the first (`pack.in_process`): no new rollout or evaluation program, the same
    trajectories, vectors and cells as the unpadded field; a loop of small calls
    pads once; big work, traced fields and `JAXFIELD_SHARED_SHAPES=0` are left
    as they are."""
    import jaxfield as jf
    from jaxfield import _rollout as R
    from jaxfield._field import evaluate as E
    from jaxfield._field import pack
    from maps import random_clutter, sample_free

    monkeypatch.setattr(pack, "_SIZES", [])
    monkeypatch.setattr(pack, "_RECENT", [])
    office = jf.build_field(jf.example_environment("office"))
    env = random_clutter(1, n_obstacles=30)
    clutter = jf.build_field(env)
    assert pack.field_shapes(clutter) != pack.field_shapes(office)
    kw = dict(dt=0.05, steps=400, integrator="euler")
    starts = sample_free(env, 16, seed=0)
    pts = sample_free(env, 300, seed=1)
    office_env = jf.example_environment("office")
    jf.rollout(office, sample_free(office_env, 16, seed=0), **kw)
    jf.evaluate(office, sample_free(office_env, 300, seed=1))   # the same batch size
    n_roll, n_eval = R._rollout._cache_size(), E._evaluate._cache_size()
    r = jf.rollout(clutter, starts, **kw)
    v = jf.evaluate(clutter, pts)
    assert R._rollout._cache_size() == n_roll, "the second map compiled its own rollout"
    assert E._evaluate._cache_size() == n_eval, "the second map compiled its own evaluation"
    assert pack.in_process(clutter, 10) is pack.in_process(clutter, 10)  # padded once
    # the same results as the field as packed
    monkeypatch.setenv("JAXFIELD_SHARED_SHAPES", "0")
    assert pack.in_process(clutter, 10) is clutter
    r0 = jf.rollout(clutter, starts, **kw)
    np.testing.assert_array_equal(np.asarray(r.positions), np.asarray(r0.positions))
    np.testing.assert_array_equal(np.asarray(r.cells), np.asarray(r0.cells))
    np.testing.assert_array_equal(np.asarray(v), np.asarray(jf.evaluate(clutter, pts)))
    monkeypatch.delenv("JAXFIELD_SHARED_SHAPES")
    # big work pays its own compilation; traced arrays are the caller's program
    assert pack.in_process(clutter, pack.SHARE_WORK + 1) is clutter
    seen = []

    def inside(f, x):
        seen.append(pack.in_process(f, 10) is f)
        return jf.evaluate(f, x)

    np.testing.assert_array_equal(np.asarray(jax.jit(inside)(clutter, pts)), np.asarray(v))
    assert seen == [True]
