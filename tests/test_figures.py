"""Every figure the docs quote equals its committed artifact (`experiments/refresh_figures.py`).

Fast: the script reads JSON and Markdown only (no jaxfield, no jax).
"""

from __future__ import annotations

import importlib.util
import json
import shutil
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("refresh_figures",
                                               ROOT / "experiments" / "refresh_figures.py")
rf = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(rf)


def test_docs_quote_their_artifacts(capsys):
    """Fails when a figure in README.md / experiments/README.md / docs/*.md drifts from
    its JSON artifact: re-run the benchmark, then `python experiments/refresh_figures.py`."""
    rc = rf.main(["--check"])
    assert rc == 0, capsys.readouterr().err


def test_every_figure_is_quoted_and_every_artifact_is_json():
    A = rf.Artifacts(ROOT)
    quoted = set()
    for path in rf.doc_files(ROOT):
        quoted |= {m.group("name") for m in rf.REGION.finditer(path.read_text())}
    assert set(rf.FIGURES) <= quoted, set(rf.FIGURES) - quoted
    for arts, _ in rf.FIGURES.values():
        for a in arts:
            A(a)  # raises FigureError on a missing or invalid file (peers.json once was)


def test_the_figures_the_issue_found_wrong_are_regions():
    """README's demo figures and the CAD build times come from their artifacts now."""
    readme = (ROOT / "README.md").read_text()
    assert "<!-- fig:demo-readme -->" in readme
    s = json.loads((ROOT / "docs/img/summary.json").read_text())
    region = readme.split("<!-- fig:demo-readme -->")[1].split("<!-- /fig -->")[0]
    assert f"{s['eval_points_per_second'] / 1e6:.1f} million points/s" in region
    assert f"built in {s['build_total_seconds']:.3f} s" in region
    exp = (ROOT / "experiments/README.md").read_text()
    cad = json.loads((ROOT / "experiments/results/cad_targets.json").read_text())["comparison"]
    region = exp.split("<!-- fig:cad-comparison-table -->")[1].split("<!-- /fig -->")[0]
    assert f"{cad['cad']['build_s']:.2f} s" in region
    assert f"{cad['polygon_64gon']['build_s']:.3f} s" in region


@pytest.fixture
def copy(tmp_path):
    """The docs and the artifacts they quote, in a scratch root."""
    for path in rf.doc_files(ROOT):
        dst = tmp_path / path.relative_to(ROOT)
        dst.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(path, dst)
    for arts, _ in rf.FIGURES.values():
        for a in arts:
            (tmp_path / a).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy(ROOT / a, tmp_path / a)
    assert rf.main(["--check", "--root", str(tmp_path)]) == 0
    return tmp_path


def test_check_fails_when_an_artifact_changes(copy):
    p = copy / "docs/img/summary.json"
    s = json.loads(p.read_text())
    s["eval_points_per_second"] *= 2
    p.write_text(json.dumps(s))
    assert rf.main(["--check", "--root", str(copy)]) == 1
    assert rf.main(["--root", str(copy)]) == 0  # rewrites the regions ...
    assert rf.main(["--check", "--root", str(copy)]) == 0  # ... which then agree
    assert f"{s['eval_points_per_second'] / 1e6:.1f} million" in (copy / "README.md").read_text()


def test_check_fails_when_a_quoted_figure_is_edited(copy):
    p = copy / "experiments/README.md"
    text = p.read_text()
    start = text.index("<!-- fig:cad-comparison-table -->")
    end = text.index("<!-- /fig -->", start)
    region = text[start:end]
    assert "| 50 / 50 |" in region
    p.write_text(text[:start] + region.replace("| 50 / 50 |", "| 49 / 50 |", 1) + text[end:])
    assert rf.main(["--check", "--root", str(copy)]) == 1


@pytest.mark.parametrize("bad", ["<!-- fig:no-such-figure -->x<!-- /fig -->",
                                 "<!-- fig:demo-readme -->unterminated"])
def test_check_fails_on_bad_regions(copy, bad):
    p = copy / "docs/index.md"
    p.write_text(p.read_text() + "\n" + bad + "\n")
    assert rf.main(["--check", "--root", str(copy)]) == 1


def test_check_fails_on_invalid_json(copy):
    (copy / "experiments/peers.json").write_text("Info: a log line\n{}")
    assert rf.main(["--check", "--root", str(copy)]) == 1
