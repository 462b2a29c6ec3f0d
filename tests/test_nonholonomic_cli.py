"""The `jaxfield nonholonomic` subcommand."""

import json
import math

from jaxfield.cli import main


def test_cli_growth(capsys):
    q = ["0", "0", "0.3", "0.6", str(0.6 + math.pi / 2)]
    assert main(["nonholonomic", "growth", "--model", "trailers", "--n", "2", "--q", *q]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["growth_vector"] == [2, 3, 4, 4, 5]
    assert out["beta"] == out["jean_beta"] == [1, 1, 2, 3, 5]
    assert out["regular"] is False


def test_cli_bad_q(capsys):
    assert main(["nonholonomic", "growth", "--model", "unicycle", "--q", "1", "2"]) == 2
    assert "needs 3 numbers" in capsys.readouterr().err
