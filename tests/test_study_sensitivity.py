"""Sensitivity designs of a study (issue 17): SALib's Sobol (Saltelli) and Morris samples for the seed, indices of
a real patient study in the known physiological direction (the HeartMate 3's speed, not the systemic resistance,
sets its flow), and bad designs as one error naming the field."""

import json

import numpy as np
import pytest
from SALib.sample import morris as morris_sample
from SALib.sample import sobol as sobol_sample

from app.engine.protocols.protocol import ProtocolError
from app.studies.runner import run_study
from app.studies.study import load_study, members
from test_studies import study_file

SOBOL = """
name: sensitivity
kind: patient
condition: hf-partial
duration_s: 10
design: {kind: sobol, n: 8, seed: 1}
parameters:
  pump_speed_rpm: {low: 3500, high: 6000}
  systemic_resistance: {low: 0.8, high: 1.2}
"""
MORRIS = SOBOL.replace("{kind: sobol, n: 8, seed: 1}", "{kind: morris, trajectories: 4, levels: 4, seed: 1}")
PROBLEM = {"num_vars": 2, "names": ["pump_speed_rpm", "systemic_resistance"], "bounds": [[3500, 6000], [0.8, 1.2]]}



def _matrix(study):
    return np.array([[m["pump_speed_rpm"], m["systemic_resistance"]] for m in members(study)])


def test_the_members_are_salibs_samples_for_the_seed(tmp_path):
    sobol = load_study(study_file(tmp_path, SOBOL))[0]
    expected = sobol_sample.sample(PROBLEM, 8, calc_second_order=False, scramble=True, seed=1)
    assert expected.shape == (8 * (2 + 2), 2) and np.array_equal(_matrix(sobol), expected)
    morris = load_study(study_file(tmp_path, MORRIS))[0]
    expected = morris_sample.sample(PROBLEM, 4, num_levels=4, seed=1)
    assert expected.shape == (4 * (2 + 1), 2) and np.array_equal(_matrix(morris), expected)
    other = load_study(study_file(tmp_path, SOBOL.replace("seed: 1", "seed: 2")))[0]
    assert not np.array_equal(_matrix(other), _matrix(sobol))  # another seed, another sample


def test_pump_speed_dominates_pump_flow_in_a_sobol_and_a_morris_study(tmp_path):
    sobol = load_study(study_file(tmp_path, SOBOL))[0]
    summary = run_study(sobol, None, tmp_path / "sobol", workers=1)
    assert summary["failed"] == 0 and summary["completed"] == 32
    flow = json.loads((tmp_path / "sobol" / "indices.json").read_text())["outputs"]["mean_q_pump_L_min"]
    assert summary["indices"]["outputs"]["mean_q_pump_L_min"] == flow
    speed, resistance = flow["pump_speed_rpm"], flow["systemic_resistance"]
    # the HeartMate 3's flow follows its speed (its H-Q curves); the resistance moves it through the afterload only
    assert speed["ST"] > 0.5 and speed["ST"] > 10 * resistance["ST"], flow
    assert speed["ST_conf"] > 0 and set(speed) == {"S1", "S1_conf", "ST", "ST_conf"}
    summary = run_study(load_study(study_file(tmp_path, MORRIS))[0], None, tmp_path / "morris", workers=1)
    flow = summary["indices"]["outputs"]["mean_q_pump_L_min"]
    assert summary["indices"]["method"] == "morris" and summary["completed"] == 12
    # mu*: the mean absolute elementary effect over a level step, L/min: faster pumps more (mu > 0)
    assert flow["pump_speed_rpm"]["mu_star"] > 5 * flow["systemic_resistance"]["mu_star"] > 0, flow
    assert flow["pump_speed_rpm"]["mu"] > 0


@pytest.mark.parametrize("change, words", [
    (("systemic_resistance: {low: 0.8, high: 1.2}", "condition: {values: [hf-partial, hf-full]}"),
     ":8: parameters.condition: a sobol design varies numeric parameters over a span {low, high}"),
    (("n: 8", "n: 10"), "design.n: 10 is not a power of 2"),
    (("n: 8", "members: 8"), "design.members: a sobol design takes no members"),
    (("{kind: sobol, n: 8, seed: 1}", "{kind: morris, trajectories: 4, levels: 3}"), "design.levels: 3 is odd"),
    (("{kind: sobol, n: 8, seed: 1}", "{kind: morris, trajectories: 4}"), "design.levels: a morris design needs levels"),
    (("{low: 0.8, high: 1.2}", "{low: 0.8, high: 0.8}"), "parameters.systemic_resistance: a sobol design needs high "
                                                         "above low"),
])
def test_a_bad_sensitivity_design_is_one_error_naming_the_field(tmp_path, change, words):
    path = study_file(tmp_path, SOBOL.replace(*change, 1))
    with pytest.raises(ProtocolError) as error:
        load_study(path)
    assert len(str(error.value).splitlines()) == 1 and words in str(error.value), str(error.value)
