"""Patient parameters as protocol and live inputs (issue 13 part 4): contractility, systemic resistance and blood
volume per segment, ramped, and changed live; ranges from limits.LIVE_PARAMETERS, the one table the API reads too."""

import numpy as np
import pytest

from app.api.run_models import RunPatch
from app.engine.execution.fast import run_fast
from app.engine.execution.loop import Engine
from app.engine.execution.program import SETPOINT_FIELDS, ProtocolProgram
from app.engine.execution.safety import SafetySupervisor
from app.engine.limits import ENGINE_STEP_S, LIVE_PARAMETERS
from app.engine.physiology.patient import X_BOUNDARY, stored_volume_m3
from app.engine.physiology.patient_params import load_patient_set
from app.engine.plant.simulated import SimulatedRig
from app.engine.protocols.protocol import ProtocolError, Schedule, parse_protocol
from app.units import abs_pa_to_gauge_mmhg, m3_to_ml

PROTOCOL = """name: inputs
rig: sota
realism: {{profile: ideal}}
segments:
  - {{name: base, duration_s: {base_s}, condition: partial, hr_bpm: 91}}
  - {{name: changed, duration_s: 6, condition: partial, hr_bpm: 91, {inputs}transition: ramp, ramp_s: 2}}
"""


def protocol(inputs: str = "", base_s: float = 6.0):
    return parse_protocol(PROTOCOL.format(inputs=inputs, base_s=base_s), "inputs.yaml")


def params_of(program: ProtocolProgram):
    return program.setpoints[SETPOINT_FIELDS.index("patient_params")]


def test_segment_factors_scale_the_espvr_and_the_systemic_resistance_and_ramp_between_segments():
    schedule = Schedule(protocol("contractility: 1.5, systemic_resistance: 0.8, "))
    base = load_patient_set("partial").kernel_params()
    assert (schedule.at(1.0).contractility, schedule.at(1.0).systemic_resistance) == (1.0, 1.0)
    mid = schedule.at(7.0)  # half-way through the 2 s ramp
    assert mid.contractility == pytest.approx(1.25) and mid.systemic_resistance == pytest.approx(0.9)
    program = ProtocolProgram(protocol("contractility: 1.5, systemic_resistance: 0.8, "))
    program.prepare(9.0, np.nan)
    assert params_of(program).p_peak_Pa == pytest.approx(1.5 * base.p_peak_Pa, rel=1e-12)
    assert params_of(program).r_s_Pa_s_per_m3 == pytest.approx(0.8 * base.r_s_Pa_s_per_m3, rel=1e-12)
    assert params_of(program).r_c_Pa_s_per_m3 == base.r_c_Pa_s_per_m3  # nothing else moves


def test_higher_resistance_raises_the_aortic_pressure_and_contractility_the_lv_peak():
    def mean_aop_and_lv_peak_mmHg(inputs):
        result = run_fast(protocol(inputs, base_s=1.0), keep_rows=True)
        assert result.state == "stopped", result.fault_cause
        late = result.column("t_s") > 5.0  # the last 2 s, after the ramp
        return (abs_pa_to_gauge_mmhg(np.mean(result.column("w_ao_Pa")[late])),
                abs_pa_to_gauge_mmhg(np.max(result.column("w_lv_Pa")[late])))
    map_base, lv_peak_base = mean_aop_and_lv_peak_mmHg("")
    map_high_r, _ = mean_aop_and_lv_peak_mmHg("systemic_resistance: 1.5, ")
    _, lv_peak_strong = mean_aop_and_lv_peak_mmHg("contractility: 1.25, ")
    assert 75.0 < map_base < 95.0
    assert map_high_r > map_base + 5.0  # R_s × 1.5; the pump's flow falls as its head rises, so less than × 1.5
    assert lv_peak_strong > lv_peak_base + 8.0  # the ESPVR's peak × 1.25 (92.5 mmHg on partial support)


@pytest.mark.parametrize("inputs, field, words", [
    ("contractility: 3, ", "contractility", "0.2-2.5 x condition"),
    ("systemic_resistance: 0.1, ", "systemic_resistance", "0.3-3 x condition"),
])
def test_a_factor_outside_its_range_names_the_field_and_the_range(inputs, field, words):
    with pytest.raises(ProtocolError) as error:
        protocol(inputs)
    assert field in str(error.value) and words in str(error.value)


def test_a_references_segment_takes_no_patient_factor():
    text = """name: refs
rig: sota
segments:
  - name: steps
    duration_s: 1
    pump_speed_rpm: 4450
    contractility: 1.2
    references: {initial: {p_lv_mmHg: 10, p_ao_mmHg: 80, h_ao_mm: 35}}
"""
    with pytest.raises(ProtocolError) as error:
        parse_protocol(text, "refs.yaml")
    assert "contractility" in str(error.value) and "no patient" in str(error.value)


def test_a_live_factor_change_ramps_at_its_rate_and_a_bad_one_changes_nothing():
    program = ProtocolProgram(protocol())
    program.prepare(1.0, np.nan)
    assert program.change("contractility", 1.5) == (1.0, 1.5)
    rate = LIVE_PARAMETERS["contractility"].rate_per_s
    program.prepare(3.0, np.nan)
    base = load_patient_set("partial").kernel_params().p_peak_Pa
    assert params_of(program).p_peak_Pa / base == pytest.approx(1.0 + 2.0 * rate)
    with pytest.raises(ValueError, match="0.3-3 x condition"):
        program.change("systemic_resistance", 9.0)
    assert program.live["systemic_resistance"] == 1.0
    program.prepare(9.0, np.nan)
    assert params_of(program).p_peak_Pa / base == pytest.approx(1.5)


def test_the_api_declares_every_live_parameter_of_the_one_table():
    schema = RunPatch.model_json_schema()["properties"]
    for name, spec in LIVE_PARAMETERS.items():
        field = schema[name]
        assert (field["minimum"], field["maximum"], field["x-unit"]) == (spec.allowed.low, spec.allowed.high, spec.unit)
        assert field.get("x-ramp-rate-per-s") == spec.rate_per_s
    assert set(RunPatch.model_fields) == set(LIVE_PARAMETERS) | {"condition"}


def _engine_run(proto):
    """A fast run as fast.run_fast makes it, keeping the program (its patient state) for the test."""
    program = ProtocolProgram(proto)
    rig = SimulatedRig(program.design, program.seed, program.realism)
    rig.plant[:] = program.initial_plant_state()
    sink = type("Sink", (), {"write_block": lambda self, rows: None, "write": lambda self, row: None})()
    report = Engine(rig, program, SafetySupervisor(), sink, ENGINE_STEP_S, chunked=True).run(paced=False)
    return program, report


def test_blood_given_in_a_ramp_is_all_there_at_its_end_and_the_circulation_conserves_it():
    program, report = _engine_run(protocol("blood_volume_change_mL: 300, ", base_s=1.0))
    assert report.state.value == "stopped"
    x, params = program.arrays.patient, params_of(program)
    start = load_patient_set("partial")
    stored_at_start = stored_volume_m3(start.initial_state(), start.kernel_params())
    assert m3_to_ml(x[X_BOUNDARY]) == pytest.approx(300.0, abs=1e-9)
    assert m3_to_ml(stored_volume_m3(x, params) - stored_at_start) == pytest.approx(300.0, abs=1e-6)


def test_more_blood_raises_the_aortic_pressure_and_less_lowers_it():
    def mean_aop_mmHg(change_mL):
        result = run_fast(protocol(f"blood_volume_change_mL: {change_mL}, ", base_s=1.0))
        assert result.state == "stopped", result.fault_cause
        late = result.column("t_s") > 5.0
        return abs_pa_to_gauge_mmhg(np.mean(result.column("w_ao_Pa")[late]))
    base = mean_aop_mmHg(0)
    assert mean_aop_mmHg(400) > base + 3.0 > base > base - 3.0 > mean_aop_mmHg(-400)


def test_blood_volume_needs_a_closed_circulation():
    text = PROTOCOL.replace("condition: partial, hr_bpm: 91, {inputs}", "condition: simaan2009, hr_bpm: 75, "
                            "blood_volume_change_mL: 100, ").format(base_s=1.0)
    with pytest.raises(ProtocolError) as error:
        parse_protocol(text, "open.yaml")
    assert "blood_volume_change_mL" in str(error.value) and "closed" in str(error.value)
