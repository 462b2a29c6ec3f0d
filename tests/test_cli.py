"""The `jaxfield` command, run in-process through `jaxfield.cli.main` (plus one
subprocess run of `python -m jaxfield --help`)."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import jaxfield as jf
from jaxfield.cli import _collisions, main
from helpers import collisions

COMMANDS = ("demo", "build", "eval", "rollout", "plot")
OFFICE = str(Path(jf.__file__).parent / "data" / "office.geojson")
REPO = Path(__file__).resolve().parents[1]

SMALL_MAP = {
    "type": "FeatureCollection",
    "features": [
        {"type": "Feature", "properties": {"role": "boundary"},
         "geometry": {"type": "Polygon",
                      "coordinates": [[[0, 0], [4, 0], [4, 3], [0, 3], [0, 0]]]}},
        {"type": "Feature", "properties": {"role": "obstacle"},
         "geometry": {"type": "Polygon",
                      "coordinates": [[[1.5, 0.8], [2.5, 0.8], [2.5, 2.2], [1.5, 2.2],
                                       [1.5, 0.8]]]}},
        {"type": "Feature", "properties": {"role": "goal"},
         "geometry": {"type": "Point", "coordinates": [3.43, 1.57]}},
        {"type": "Feature", "properties": {"role": "starts"},
         "geometry": {"type": "MultiPoint", "coordinates": [[0.4, 0.5], [0.6, 2.6], [2.0, 2.7]]}},
    ],
}


def _png(path):
    with open(path, "rb") as f:
        return f.read(8) == b"\x89PNG\r\n\x1a\n"


def _one_error_line(capsys):
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert lines[0].startswith("jaxfield: error: "), err
    assert "Traceback" not in err
    return lines[0]


@pytest.fixture(scope="module")
def small_map(tmp_path_factory):
    p = tmp_path_factory.mktemp("maps") / "small.geojson"
    p.write_text(json.dumps(SMALL_MAP))
    return p


@pytest.fixture(scope="module")
def office_field(tmp_path_factory):
    out = tmp_path_factory.mktemp("office") / "field.npz"
    assert main(["build", OFFICE, "--out", str(out)]) == 0
    return out


def test_help_lists_every_command(capsys):
    assert main(["--help"]) == 0
    text = capsys.readouterr().out
    for cmd in COMMANDS:
        assert cmd in text


def test_python_dash_m_help():
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    res = subprocess.run(
        [sys.executable, "-m", "jaxfield", "--help"],
        cwd=REPO, env=env, capture_output=True, text=True, timeout=120,
    )
    assert res.returncode == 0, res.stderr
    for cmd in COMMANDS:
        assert cmd in res.stdout


def test_usage_errors_are_one_line(capsys):
    assert main([]) == 2
    _one_error_line(capsys)
    assert main(["frobnicate"]) == 2
    assert "frobnicate" in _one_error_line(capsys)
    assert main(["demo", "--dt", "0"]) == 2
    assert "--dt" in _one_error_line(capsys)
    assert main(["build"]) == 2
    _one_error_line(capsys)


def test_demo_quick(tmp_path, capsys):
    assert main(["demo", "--trajectories", "20", "--quick", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "collisions     0" in out
    assert _png(tmp_path / "field.png")
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["collisions"] == 0
    assert s["success_rate"] == 1.0
    assert s["trajectories"] == 20 + s["map_starts"]
    assert s["reached"] == s["trajectories"]
    assert s["eval_points"] == 10**5 and s["eval_points_per_second"] > 0
    assert s["points_checked"] == s["trajectories"] * (s["steps"] + 1)
    assert set(s["build_seconds"]) >= {"decompose", "plan", "pack"}


def test_collision_check_is_not_vacuous():
    env = jf.example_environment("office")
    through_wall = np.stack([np.linspace(5.0, 5.0, 50), np.linspace(4.0, 6.0, 50)], axis=1)
    along_free = np.stack([np.linspace(8.0, 9.0, 50), np.linspace(6.0, 6.0, 50)], axis=1)
    # a polyline whose points are all free but whose middle segment crosses a wall
    jump = np.array([[5.0, 4.5]] * 25 + [[5.0, 5.5]] * 25)
    nan = along_free.copy()
    nan[10] = np.nan
    bad, n = _collisions(env.free, np.stack([through_wall, along_free, jump, nan]))
    assert n == 200
    assert bad.tolist() == [True, False, True, True]


def test_office_round_trip(office_field, tmp_path, capsys):
    field = jf.load_field(office_field)
    env = jf.example_environment("office")
    pts = np.array([[1.0, 3.0], [12.0, 6.0], [5.0, 5.0], [18.0, 8.0]])  # (5, 5) is a wall
    np.save(tmp_path / "p.npy", pts)
    np.savetxt(tmp_path / "p.csv", pts, delimiter=",")
    f = str(office_field)
    assert main(["eval", f, str(tmp_path / "p.npy"), "--out", str(tmp_path / "v.npy")]) == 0
    assert main(["eval", f, str(tmp_path / "p.csv"), "--out", str(tmp_path / "w.npy")]) == 0
    v, w = np.load(tmp_path / "v.npy"), np.load(tmp_path / "w.npy")
    assert v.shape == (4, 2)
    np.testing.assert_allclose(v, np.asarray(jf.evaluate(field, pts)), equal_nan=True)
    np.testing.assert_allclose(v, w, equal_nan=True)
    assert np.isnan(v[2]).all() and np.isfinite(v[[0, 1, 3]]).all()

    traj = tmp_path / "traj.npz"
    assert main(["rollout", f, "--starts", "8", "--steps", "2500", "--out", str(traj)]) == 0
    assert "success rate 1.000" in capsys.readouterr().out
    with np.load(traj) as z:
        assert z["positions"].shape == (8, 2501, 2)
        assert z["reached"].all()
        assert (z["steps_to_goal"] > 0).all()
        c = collisions(env.free, z["positions"])  # saved states and chords
        assert not c, str(c)

    fig = tmp_path / "fig.png"
    assert main(["plot", str(office_field), "--out", str(fig), "--rollout-file", str(traj)]) == 0
    assert _png(fig)


def test_small_map_round_trip(small_map, tmp_path, capsys):
    out = tmp_path / "small.npz"
    assert main(["build", str(small_map), "--method", "triangles", "--plan", "bfs",
                 "--radius", "0.1", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "unreachable  0 cells" in text
    field = jf.load_field(out)
    # the inflated free space is what the field covers: 0.05 from the wall is outside
    v = np.asarray(jf.evaluate(field, np.array([[0.05, 1.5], [0.5, 1.5]])))
    assert np.isnan(v[0]).all() and np.isfinite(v[1]).all()

    starts = tmp_path / "starts.txt"
    np.savetxt(starts, np.array(SMALL_MAP["features"][3]["geometry"]["coordinates"]))
    traj = tmp_path / "t.npz"
    assert main(["rollout", str(out), "--starts-file", str(starts), "--steps", "1500",
                 "--out", str(traj)]) == 0
    with np.load(traj) as z:
        assert z["positions"].shape == (3, 1501, 2)
        assert z["reached"].all()
    fig = tmp_path / "small.png"
    assert main(["plot", str(out), "--out", str(fig), "--trajectories", "5"]) == 0
    assert _png(fig)


@pytest.mark.parametrize("method", ["convex", "trapezoids"])
def test_small_map_methods(small_map, tmp_path, method):
    out = tmp_path / f"{method}.npz"
    assert main(["build", str(small_map), "--method", method, "--goal", "3.5", "2.5",
                 "--out", str(out)]) == 0
    field = jf.load_field(out)
    np.testing.assert_allclose(np.asarray(field.goal), [3.5, 2.5], rtol=1e-6)


def test_missing_map_file(tmp_path, capsys):
    assert main(["build", str(tmp_path / "nope.geojson"), "--out", str(tmp_path / "f.npz")]) == 2
    assert "nope.geojson" in _one_error_line(capsys)


def test_missing_field_file(tmp_path, capsys):
    np.save(tmp_path / "p.npy", np.zeros((2, 2)))
    assert main(["eval", str(tmp_path / "nope.npz"), str(tmp_path / "p.npy"),
                 "--out", str(tmp_path / "v.npy")]) == 2
    assert "nope.npz" in _one_error_line(capsys)


def test_corrupt_field_file(tmp_path, capsys):
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"PK\x03\x04 this is not a zip archive")
    assert main(["rollout", str(bad), "--out", str(tmp_path / "t.npz")]) == 2
    assert "bad.npz" in _one_error_line(capsys)
    np.savez(bad, something=np.zeros(3))  # a real npz, not a field
    assert main(["plot", str(bad), "--out", str(tmp_path / "f.png")]) == 2
    _one_error_line(capsys)


def test_goal_in_obstacle(small_map, tmp_path, capsys):
    out = str(tmp_path / "f.npz")
    assert main(["build", str(small_map), "--goal", "2.0", "1.5", "--out", out]) == 2
    assert "goal" in _one_error_line(capsys)
    assert not (tmp_path / "f.npz").exists()


def test_bad_points(office_field, tmp_path, capsys):
    f, out = str(office_field), str(tmp_path / "v.npy")
    np.save(tmp_path / "p3.npy", np.zeros((4, 3)))
    assert main(["eval", f, str(tmp_path / "p3.npy"), "--out", out]) == 2
    assert "(N, 2)" in _one_error_line(capsys)
    (tmp_path / "p.csv").write_text("1,2\nthree,4\n")
    assert main(["eval", f, str(tmp_path / "p.csv"), "--out", out]) == 2
    _one_error_line(capsys)
    assert main(["eval", f, str(tmp_path / "none.npy"), "--out", out]) == 2
    assert "none.npy" in _one_error_line(capsys)


def test_radius_too_large(small_map, tmp_path, capsys):
    assert main(["build", str(small_map), "--radius", "5", "--out", str(tmp_path / "f.npz")]) == 2
    _one_error_line(capsys)
