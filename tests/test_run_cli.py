"""`hmcl run`: the JSON schema of issue 3, overrides, reproducibility, pacing and one-line errors (exit 2)."""

import json
import time

import pytest

from app.cli import main

SHORT = """\
name: short-partial
rig: atraumatic
segments:
  - name: partial
    duration_s: {duration}
    condition: partial
    hr_bpm: 91
    analysis: {{start_s: {start}, end_s: {duration}}}
"""

ERROR_KEYS = {"e_rmse_mmHg", "e_max_mmHg", "e_star_rmse_mmHg", "e_star_max_mmHg"}


@pytest.fixture(scope="module")
def short_protocol(tmp_path_factory):
    path = tmp_path_factory.mktemp("protocols") / "short.yaml"
    path.write_text(SHORT.format(duration=2.0, start=1.0))
    return path


def run_json(capsys, *args) -> dict:
    assert main(["run", *map(str, args), "--fast", "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def test_json_follows_the_issue_schema(capsys, short_protocol):
    """{protocol, design, controller, state, fault_cause, segments: [{name, start_s, end_s, metrics: M}],
    rig_edges}, M as in issue 3; state and fault_cause as the engine path's."""
    out = run_json(capsys, short_protocol)
    assert set(out) == {"protocol", "design", "controller", "realism", "state", "fault_cause", "segments",
                        "rig_edges"}
    assert (out["state"], out["fault_cause"], out["rig_edges"]) == ("stopped", None, [])
    assert out["realism"] == "default"
    assert (out["protocol"], out["design"], out["controller"]) == ("short-partial", "atraumatic", "mimo")
    (seg,) = out["segments"]
    assert (seg["name"], seg["start_s"], seg["end_s"]) == ("partial", 1.0, 2.0)
    m = seg["metrics"]
    assert set(m) == {"p_lv", "p_ao", "h_ao", "x_hv", "q_pump", "q_back", "saturated_fraction", "suction_beats"}
    assert set(m["p_lv"]) == set(m["p_ao"]) == ERROR_KEYS
    assert set(m["h_ao"]) == {"mean_mm", "std_mm", "max_dev_pct"}
    assert set(m["x_hv"]) == {"mean_steps", "std_steps"}
    assert set(m["q_pump"]) == {"mean_L_min", "min_L_min"} and set(m["q_back"]) == {"mean_L_min"}
    assert set(m["saturated_fraction"]) == {"valve_lv", "valve_ao", "pinch_valve"}
    assert 30.0 < m["h_ao"]["mean_mm"] < 40.0 and 1.0 < m["q_pump"]["mean_L_min"] < 4.0
    assert all(0.0 <= f <= 1.0 for f in m["saturated_fraction"].values())


def test_design_and_controller_override_the_protocol(capsys, short_protocol):
    """--design sota drops x_hv and names the gear pump; --controller siso is reported."""
    out = run_json(capsys, short_protocol, "--design", "sota", "--controller", "siso")
    assert (out["design"], out["controller"]) == ("sota", "siso")
    m = out["segments"][0]["metrics"]
    assert "x_hv" not in m and set(m["saturated_fraction"]) == {"valve_lv", "valve_ao", "gear_pump"}


def test_seed_reproduces_a_run(capsys, short_protocol):
    """The same --seed prints the same figures; another seed other noise, offsets and mismatch."""
    a = run_json(capsys, short_protocol, "--seed", 7)
    b = run_json(capsys, short_protocol, "--seed", 7)
    c = run_json(capsys, short_protocol, "--seed", 8)
    assert a == b
    assert a["segments"][0]["metrics"]["p_lv"] != c["segments"][0]["metrics"]["p_lv"]


def test_realism_option_chooses_the_profile(capsys, short_protocol):
    """--realism ideal removes the sensor errors; thesis-rig is the noisier rig; the JSON names it."""
    ideal = run_json(capsys, short_protocol, "--realism", "ideal")
    thesis = run_json(capsys, short_protocol, "--realism", "thesis-rig")
    assert (ideal["realism"], thesis["realism"]) == ("ideal", "thesis-rig")
    e_star = [r["segments"][0]["metrics"]["p_lv"]["e_star_rmse_mmHg"] for r in (ideal, thesis)]
    assert e_star[0] < e_star[1]


def test_table_output_names_the_window(capsys, short_protocol):
    assert main(["run", str(short_protocol), "--fast"]) == 0
    out = capsys.readouterr().out
    assert "short-partial" in out and "partial" in out and "mmHg" in out


def test_without_fast_the_run_is_paced(capsys, tmp_path):
    """Without --fast simulated time is held to the wall clock."""
    path = tmp_path / "paced.yaml"
    path.write_text(SHORT.format(duration=0.3, start=0.0))
    main(["run", str(path), "--fast", "--json"])
    capsys.readouterr()
    start = time.monotonic()
    assert main(["run", str(path), "--json"]) == 0
    assert time.monotonic() - start >= 0.28
    assert json.loads(capsys.readouterr().out)["segments"][0]["end_s"] == 0.3


@pytest.mark.parametrize("args, words", [
    (["--design", "gearless"], ["design 'gearless'", "sota, atraumatic"]),
    (["--controller", "pid"], ["controller 'pid'", "siso, mimo, mimo-ff"]),
    (["--seed", "-1"], ["seed -1", "0 or more"]),
    (["--realism", "perfect"], ["realism 'perfect'", "default, ideal, thesis-rig"]),
    (["--realism", "ideal", "--driver", "sim"], ["--realism", "realism.profile"]),
])
def test_bad_options_are_one_line_errors(capsys, short_protocol, args, words):
    assert main(["run", str(short_protocol), "--fast", *args]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    line = captured.err.strip()
    assert "\n" not in line and all(w in line for w in words)


def test_bad_protocol_names_file_and_field(capsys, tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text(SHORT.format(duration=2.0, start=1.0).replace("hr_bpm: 91", "hr_bpm: 400"))
    assert main(["run", str(path), "--fast", "--json"]) == 2
    err = capsys.readouterr().err.strip()
    assert str(path) in err and "hr_bpm" in err and "30-220" in err
    assert main(["run", str(tmp_path / "missing.yaml"), "--fast"]) == 2
    assert "missing.yaml" in capsys.readouterr().err
