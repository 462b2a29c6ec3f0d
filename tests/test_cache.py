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
