"""`hmcl simulate`: JSON keys, CSV columns, readable table, bad input -> one line, exit 2, nothing written."""

import csv
import json
import re
from importlib import resources

import numpy as np
import pytest

from app.cli import main

KEYS = {"mean_p_la_mmHg", "mean_p_ao_mmHg", "p_lv_max_mmHg", "p_lv_min_mmHg", "p_ao_max_mmHg", "p_ao_min_mmHg",
        "mean_q_pump_L_min", "min_q_pump_L_min", "cardiac_output_L_min", "mean_q_aortic_valve_L_min",
        "aortic_valve_open_beats", "beats", "total_volume_drift_mL", "suction_beats", "suction_beat_times_s",
        "mean_p_ra_mmHg", "dp_lv_max_mmHg_s", "dp_lv_min_mmHg_s", "lag_lv_rmse_mmHg", "lag_ao_rmse_mmHg"}
COLUMNS = ["t_s", "p_lv_mmHg", "p_ao_mmHg", "p_la_mmHg", "v_lv_mL", "q_pump_L_min", "q_aortic_valve_L_min",
           "q_mitral_L_min"]


def run_json(capsys, *argv):
    assert main(["simulate", *argv, "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def test_json_summary_and_csv(capsys, tmp_path):
    out = tmp_path / "wave.csv"
    s = run_json(capsys, "--condition", "full", "--hr", "91", "--duration", "8", "--out", str(out))
    assert KEYS <= set(s)
    assert s["aortic_valve_open_beats"] == 0 and s["beats"] >= 10
    assert abs(s["total_volume_drift_mL"]) < 0.1
    with out.open() as f:
        rows = list(csv.reader(f))
    assert rows[0] == COLUMNS
    assert len(rows) - 1 == 16000
    assert float(rows[-1][0]) == pytest.approx(8.0)


def test_speed_and_no_pump_options(capsys):
    default = run_json(capsys, "--condition", "partial", "--hr", "91", "--duration", "8")
    faster = run_json(capsys, "--condition", "partial", "--hr", "91", "--duration", "8", "--speed", "5450")
    assert faster["mean_q_pump_L_min"] > default["mean_q_pump_L_min"]
    off = run_json(capsys, "--condition", "partial", "--hr", "91", "--duration", "8", "--no-pump")
    assert off["mean_q_pump_L_min"] == 0.0 and off["cardiac_output_L_min"] == off["mean_q_aortic_valve_L_min"]


def test_simaan_preset_without_pump(capsys):
    s = run_json(capsys, "--condition", "partial", "--patient", "simaan2009", "--hr", "75", "--duration", "12",
                 "--no-pump")
    assert s["p_ao_max_mmHg"] == pytest.approx(117.0, abs=3.0)
    assert s["p_ao_min_mmHg"] == pytest.approx(77.0, abs=3.0)
    assert s["cardiac_output_L_min"] == pytest.approx(5.21, abs=0.2)


def test_table_output(capsys):
    assert main(["simulate", "--condition", "partial", "--hr", "91", "--duration", "8"]) == 0
    text = capsys.readouterr().out
    assert "partial, 91 bpm, 4450 rpm" in text and "cardiac_output_L_min" in text


def bad_patient_file(tmp_path):
    text = resources.files("app.engine.physiology").joinpath("data", "patients", "hf-full.yaml").read_text()
    path = tmp_path / "bad.yaml"
    path.write_text(re.sub(r"r_s_mmHg_s_per_mL: \S+", "r_s_mmHg_s_per_mL: 12", text))
    return str(path)


@pytest.mark.parametrize("argv, needle", [
    (["--condition", "medium", "--hr", "91", "--duration", "5"], "condition 'medium'"),
    (["--condition", "full", "--hr", "250", "--duration", "5"], "heart rate 250 bpm is outside the allowed range 30-220"),
    (["--condition", "full", "--hr", "91", "--duration", "0"], "duration 0 s is outside the allowed range"),
    (["--condition", "full", "--hr", "91", "--duration", "1e6"], "duration 1e+06 s is outside the allowed range"),
    (["--condition", "full", "--hr", "91", "--duration", "5", "--speed", "9500"],
     "pump speed 9500 rpm is outside the allowed range 0-9000"),
    (["--condition", "full", "--hr", "91", "--duration", "2"], "fewer than 10 complete beats"),
    (["--condition", "full", "--hr", "91", "--duration", "5", "--patient", "nobody"], "patient 'nobody'"),
    (["--condition", "full", "--hr", "91", "--duration", "5", "--patient", "BAD"],
     "r_s_mmHg_s_per_mL = 12 is outside the allowed range 0.2-5"),
    (["--condition", "full", "--duration", "8", "--contractility", "5"],
     "contractility 5 x condition is outside the allowed range 0.2-2.5 x condition"),
    (["--condition", "full", "--duration", "8", "--patient", "simaan2009", "--blood-volume-change-mL", "100"],
     "open circulation: blood volume needs a closed one"),
])
def test_bad_input_one_line_exit_2_nothing_written(capsys, tmp_path, argv, needle):
    out = tmp_path / "never.csv"
    argv = [bad_patient_file(tmp_path) if a == "BAD" else a for a in argv]
    assert main(["simulate", *argv, "--out", str(out)]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    err = captured.err.strip()
    assert "\n" not in err and err.startswith("hmcl: error:") and needle in err
    assert not out.exists()


def test_library_condition_with_its_own_heart_rate_and_no_pump(capsys):
    s = run_json(capsys, "--condition", "healthy", "--duration", "10")
    assert s["mean_q_pump_L_min"] == 0.0 and s["aortic_valve_open_beats"] == 10
    assert s["beats"] == 12  # 75 bpm, the condition's own rate, over 10 s


def test_suction_beats_and_their_times_in_the_json(capsys):
    s = run_json(capsys, "--condition", "hypovolemia", "--speed", "7000", "--duration", "30")
    assert s["suction_beats"] == 10
    times = s["suction_beat_times_s"]
    assert len(times) >= 10 and times == sorted(times) and times[-1] <= 30.0
    assert np.all(np.diff(times) > 0.5 * 60.0 / 91.0)  # at most one entry per beat


def test_patient_inputs_move_the_hemodynamics_and_the_given_blood_is_conserved(capsys):
    base = run_json(capsys, "--condition", "hf-partial", "--duration", "15")
    more_blood = run_json(capsys, "--condition", "hf-partial", "--duration", "15", "--blood-volume-change-mL", "300")
    stronger = run_json(capsys, "--condition", "hf-partial", "--duration", "15", "--contractility", "1.3")
    assert more_blood["mean_p_la_mmHg"] > base["mean_p_la_mmHg"] + 2.0  # congestion
    assert abs(more_blood["total_volume_drift_mL"]) < 1e-6  # the 300 mL given are counted, not lost
    assert stronger["p_lv_max_mmHg"] > base["p_lv_max_mmHg"] + 5.0
