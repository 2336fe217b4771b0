"""`hmcl analyze`: figures of the reference behaviour, table or JSON, bad poles exit 2."""

import json

import pytest

import app.cli
from app.cli import main


@pytest.fixture(autouse=True)
def only_analyze(monkeypatch):
    """Isolate from other subcommands' modules: register analyze alone."""
    assert "analyze" in app.cli.COMMAND_MODULES
    monkeypatch.setattr(app.cli, "COMMAND_MODULES", ("analyze",))


def test_json_gives_the_thesis_figures(capsys):
    assert main(["analyze", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["G_c1"]["bandwidth_Hz"] == pytest.approx(19.05, rel=0.01)
    assert result["G_c3"]["settling_time_s"] == pytest.approx(1.4744, rel=0.01)
    assert result["G_c3"]["coefficients"]["a31"] == pytest.approx(78.02)


def test_table_names_both_filters_and_the_figures(capsys):
    assert main(["analyze", "--pressure-pole", "-70", "--level-poles", "-4", "-4", "-4"]) == 0
    out = capsys.readouterr().out
    assert "G_c1 = G_c2" in out and "G_c3" in out
    assert "11.14" in out  # 70 rad/s / 2π
    assert "a30 = 64" in out  # 4³


@pytest.mark.parametrize("argv", [["--pressure-pole", "20"], ["--pressure-pole", "-9000"],
                                  ["--level-poles", "-5", "-5", "1"], ["--pressure-pole", "nan"]])
def test_bad_poles_give_one_line_and_exit_2(argv, capsys):
    assert main(["analyze", *argv]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and "allowed range" in lines[0] and "rad/s" in lines[0]
