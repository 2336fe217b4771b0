"""The condition library (issue 13 item 3): each condition hits its own targets; files validated on load."""

import re
from importlib import resources

import pytest
from fastapi.testclient import TestClient

from api_support import bearer, open_context
from app.api.app import create_app
from app.engine.physiology.conditions import evaluate
from app.engine.physiology.patient_params import CONDITION_NAMES, load_patient_file, load_patient_set


@pytest.mark.parametrize("name", CONDITION_NAMES)
def test_condition_hits_its_own_targets(name):
    condition = load_patient_set(name)
    assert condition.sources and condition.targets and condition.description
    missed = [f"{r.target.quantity} = {r.value:.3g} not in [{r.target.low:g}, {r.target.high:g}]"
              + (f" at {r.target.speed_rpm:g} rpm" if r.target.speed_rpm is not None else "")
              for r in evaluate(condition) if r.target.binding and not r.met]
    assert not missed, missed


def test_library_conditions_use_the_closed_circulation_and_bring_their_operating_point():
    for name in CONDITION_NAMES:
        assert load_patient_set(name).parameters.circulation == "closed", name
    assert load_patient_set("hf-full").default_pump_speed_rpm == 5450
    assert load_patient_set("healthy").pump is False and load_patient_set("healthy").default_heart_rate_bpm == 75
    assert load_patient_set("exercise").default_heart_rate_bpm > 91


def _text(name):
    return resources.files("app.engine.physiology").joinpath("data", "patients", f"{name}.yaml").read_text()


@pytest.mark.parametrize("edit, needle", [
    (lambda t: t.replace("quantity: mean_p_ao_mmHg", "quantity: mean_p_xx_mmHg", 1), "quantity"),
    (lambda t: t.replace("low: 81, high: 87", "low: 87, high: 81", 1), "high 81 must be at least low 87"),
    (lambda t: re.sub(r"c_sv_mL_per_mmHg: \S+", "c_sv_mL_per_mmHg: 900", t),
     "c_sv_mL_per_mmHg = 900 is outside the allowed range 5-200"),
    (lambda t: t.replace("circulation: closed", "circulation: half"), "circulation"),
])
def test_bad_condition_file_names_file_and_field(tmp_path, edit, needle):
    path = tmp_path / "bad.yaml"
    path.write_text(edit(_text("hf-partial")))
    with pytest.raises(ValueError) as error:
        load_patient_file(path)
    message = str(error.value)
    assert message.startswith(str(path)) and needle in message and "\n" not in message


def test_conditions_route_lists_the_library(tmp_path):
    context, tokens = open_context(tmp_path)
    with TestClient(create_app(context)) as client:
        assert client.get("/api/v1/conditions").status_code == 401
        answer = client.get("/api/v1/conditions", headers=bearer(tokens["viewer"]))
    assert answer.status_code == 200
    body = {c["name"]: c for c in answer.json()}
    assert list(body) == list(CONDITION_NAMES)
    assert body["hf-full"]["default_pump_speed_rpm"] == 5450 and body["hf-full"]["aliases"] == ["full"]
    assert body["healthy"]["pump"] is False and body["healthy"]["circulation"] == "closed"
    assert all(c["targets"] and c["sources"] for c in body.values())


def test_a_condition_starts_from_its_base_and_a_bad_base_is_named(tmp_path):
    hypo, full = load_patient_set("hypovolemia"), load_patient_set("hf-full")
    assert hypo.base == "hf-full" and hypo.parameters.p_peak_mmHg == full.parameters.p_peak_mmHg
    assert hypo.parameters.initial_v_sv_mL == full.parameters.initial_v_sv_mL - 500.0
    path = tmp_path / "orphan.yaml"
    path.write_text(_text("hypovolemia").replace("base: hf-full", "base: nobody"))
    with pytest.raises(ValueError, match=r"orphan.yaml: base 'nobody' is not a condition"):
        load_patient_file(path)
