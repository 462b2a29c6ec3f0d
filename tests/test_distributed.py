"""More than one process: two CPU processes on localhost (`jax.distributed`, gloo)
give the results of one process (`jaxfield.distributed`).

The two-process run has a hard time limit (the launcher stops its processes after
`timeout`), so it can never hang the suite; a failure shows the processes' stderr.
"""

from __future__ import annotations

import json
import sys
import textwrap
import threading
import time
from pathlib import Path

import numpy as np
import jax
import pytest
from shapely import affinity

import jaxfield as jf
import jaxfield.distributed as jd
from maps import sample_free, u_trap

ROOT = Path(__file__).resolve().parents[1]
OFFSET = np.array([5e5, 5e6])   # UTM-like: the field keeps an origin, the rollout gathers

# every process runs the two jobs of `python -m jaxfield.distributed` (SPMD)
JOB = textwrap.dedent(
    """
    import sys
    sys.path.insert(0, {root!r})   # this checkout's jaxfield
    from jaxfield.distributed import main
    d = {d!r}
    rc = main(["evaluate", d + "/field.npz", d + "/points.npy", "--out", d + "/v2.npy"])
    rc = rc or main(["rollout", d + "/field.npz", "--starts-file", d + "/starts.npy",
                     "--steps", "300", "--save-every", "20", "--out", d + "/r2.npz"])
    sys.exit(rc)
    """
)


def test_two_processes_equal_one_process(tmp_path, monkeypatch):
    env = u_trap()
    pts = sample_free(env, 301, 1)          # odd: the split pads with NaN rows
    pts[7] = [-5.0, -5.0]                   # outside the free space
    pts[8] = np.nan
    env = jf.Environment(affinity.translate(env.free, *OFFSET), np.asarray(env.goal) + OFFSET, None)
    pts = pts + OFFSET
    field = jf.build_field(env)
    assert field.info.origin is not None
    jf.save_field(field, tmp_path / "field.npz")
    np.save(tmp_path / "points.npy", pts)
    np.save(tmp_path / "starts.npy", pts[:41])

    monkeypatch.setenv("JAX_PLATFORMS", "cpu")
    monkeypatch.delenv("XLA_FLAGS", raising=False)   # one CPU device per process
    out, err = tmp_path / "stdout.txt", tmp_path / "stderr.txt"
    status = {}
    with open(out, "w") as fo, open(err, "w") as fe:
        cmd = [sys.executable, "-c", JOB.format(root=str(ROOT), d=str(tmp_path))]
        run = threading.Thread(target=lambda: status.update(
            rc=jd.launch(cmd, 2, timeout=100, stdout=fo, stderr=fe)))
        t0 = time.perf_counter()
        run.start()
        # the one-process results, computed meanwhile (the same saved field and options)
        field = jf.load_field(tmp_path / "field.npz")
        v1 = np.asarray(jf.evaluate(field, pts), np.float64)
        r1 = jf.rollout(field, pts[:41], dt=0.02, steps=300, save_every=20)
        run.join(timeout=115)
    wall = time.perf_counter() - t0
    stdout, stderr = out.read_text(), err.read_text()
    assert not run.is_alive(), f"the launcher did not return; stderr:\n{stderr[-4000:]}"
    assert status["rc"] == 0, f"two-process run failed (exit {status['rc']}); stderr:\n{stderr[-4000:]}"

    lines = [json.loads(s) for s in stdout.splitlines() if s.startswith("{")]
    assert [(s["job"], s["processes"], s["devices"], s["mesh"]) for s in lines] == \
        [("evaluate", 2, 2, 2), ("rollout", 2, 2, 2)], stdout
    v2 = np.load(tmp_path / "v2.npy")
    np.testing.assert_array_equal(v2, v1)   # NaN rows in the same places
    r2 = np.load(tmp_path / "r2.npz")
    for name in ("positions", "cells", "reached", "steps_to_goal"):
        np.testing.assert_array_equal(r2[name], np.asarray(getattr(r1, name)), err_msg=name)
    # not a vacuous comparison: NaN rows where expected, finite ones elsewhere, arrivals
    assert np.isnan(v1[[7, 8]]).all() and np.isfinite(np.delete(v1, [7, 8], 0)).all()
    assert r2["positions"].dtype == np.float64 and r2["reached"].sum() >= 20, wall


def test_launcher_environment_failure_and_timeout(capfd):
    """`python -m jaxfield.distributed -n 2 -- CMD` (run here: no JAX job) sets each
    process's variables, returns the failing process's status, and stops
    everything at the time limit."""
    show = ("import os, sys; e = os.environ; print(e['JAXFIELD_PROCESS_ID'], "
            "e['JAXFIELD_NUM_PROCESSES'], e['JAX_COORDINATOR_ADDRESS'], flush=True); "
            "sys.exit(3 * int(e['JAXFIELD_PROCESS_ID']))")
    assert jd.main(["-n", "2", "--port", "23456", "--", sys.executable, "-c", show]) == 3
    lines = sorted(capfd.readouterr().out.split("\n")[:2])
    assert lines == ["0 2 127.0.0.1:23456", "1 2 127.0.0.1:23456"]
    t0 = time.perf_counter()
    assert jd.launch([sys.executable, "-c", "import time; time.sleep(60)"], 2, timeout=0.5) == 124
    assert time.perf_counter() - t0 < 10 and "timed out" in capfd.readouterr().err


def test_a_job_with_n_relaunches_itself(monkeypatch):
    seen = []
    monkeypatch.setattr(jd, "launch", lambda cmd, n, **kw: seen.append((cmd, n, kw)) or 0)
    assert jd.main(["-n", "3", "--timeout", "9", "rollout", "f.npz", "--steps", "10"]) == 0
    assert seen == [([sys.executable, "-m", "jaxfield.distributed", "rollout", "f.npz",
                      "--steps", "10"], 3, {"port": None, "timeout": 9.0})]
    with pytest.raises(SystemExit):
        jd.main(["rollout", "f.npz", "--", "echo"])   # a command needs -n and no job


def test_gather_on_one_process():
    r = jd.gather({"a": jax.numpy.arange(3), "b": np.ones(2), "c": None})
    assert isinstance(r["a"], np.ndarray) and r["a"].tolist() == [0, 1, 2] and r["c"] is None
