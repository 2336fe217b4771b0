"""Protocols as data: shipped files load, bad files name file, line, field and range; set-points over time."""

import textwrap
from pathlib import Path

import pytest

from app.engine.limits import ENGINE_STEP_S
from app.engine.plant.realism import REALISM_PROFILES
from app.engine.protocols.protocol import ProtocolError, Schedule, load_protocol, parse_protocol
from app.units import PA_PER_MMHG, gauge_mmhg_to_abs_pa

PROTOCOLS = Path(__file__).resolve().parent.parent / "protocols"
SHIPPED = ("partial-91", "full-91", "partial-60", "partial-120", "full-60", "full-120",
           "partial-to-full-step", "hr-steps", "decoupling-steps")


def write(tmp_path, text, name="p.yaml"):
    path = tmp_path / name
    path.write_text(textwrap.dedent(text).lstrip())
    return path


def p_peak_mmHg(setpoints):
    return setpoints.patient_params.p_peak_Pa / PA_PER_MMHG


@pytest.mark.parametrize("name", SHIPPED)
def test_every_shipped_protocol_loads_and_expands(name):
    protocol = load_protocol(PROTOCOLS / f"{name}.yaml")
    assert protocol.name == name
    schedule = Schedule(protocol)
    assert schedule.at(0.0).segment_index == 0
    assert schedule.analysis_windows_s()


def test_the_library_is_exactly_the_shipped_set():
    assert sorted(p.stem for p in PROTOCOLS.glob("*.yaml")) == sorted(SHIPPED)


@pytest.mark.parametrize("condition", ["partial", "full"])
@pytest.mark.parametrize("hr", [60, 91, 120])
def test_steady_protocols_run_20_s_with_the_last_10_s_analysed(condition, hr):
    protocol = load_protocol(PROTOCOLS / f"{condition}-{hr}.yaml")
    schedule = Schedule(protocol)
    assert protocol.duration_s >= 20.0
    (_, start, end), = schedule.analysis_windows_s()
    assert end == protocol.duration_s and end - start == pytest.approx(10.0)
    late = schedule.at(15.0)
    assert late.hr_bpm == hr and late.in_analysis
    assert late.pump_speed_rpm == {"partial": 4450.0, "full": 5450.0}[condition]
    assert p_peak_mmHg(late) == pytest.approx({"partial": 92.5, "full": 40.0}[condition])


def test_partial_to_full_step_changes_speed_and_espvr_peak_at_5_s():
    protocol = load_protocol(PROTOCOLS / "partial-to-full-step.yaml")
    schedule = Schedule(protocol)
    assert protocol.duration_s == pytest.approx(15.0)
    before, after = schedule.at(5.0 - ENGINE_STEP_S), schedule.at(10_000 * ENGINE_STEP_S)
    assert (before.pump_speed_rpm, p_peak_mmHg(before)) == pytest.approx((4450.0, 92.5))
    assert (after.pump_speed_rpm, p_peak_mmHg(after)) == pytest.approx((5450.0, 40.0))
    assert before.hr_bpm == after.hr_bpm == 91.0
    assert 5.0 in schedule.breakpoints_s


def test_hr_steps_go_60_91_120_in_partial_support():
    schedule = Schedule(load_protocol(PROTOCOLS / "hr-steps.yaml"))
    assert [schedule.at(t).hr_bpm for t in (1.0, 21.0, 41.0)] == [60.0, 91.0, 120.0]
    assert {schedule.at(t).patient_set.name for t in (1.0, 21.0, 41.0)} == {"hf-partial"}


def test_decoupling_steps_move_one_output_at_a_time():
    protocol = load_protocol(PROTOCOLS / "decoupling-steps.yaml")
    assert protocol.rig == "sota"
    schedule = Schedule(protocol)
    values = [schedule.at(t).references_abs_Pa_m for t in (0.0, 2.5, 5.0, 7.5)]
    changed = [[i for i in range(3) if a[i] != b[i]] for a, b in zip(values, values[1:])]
    assert changed == [[0], [1], [2]]
    assert values[0][:2] == pytest.approx((gauge_mmhg_to_abs_pa(20.0), gauge_mmhg_to_abs_pa(80.0)))
    assert schedule.at(1.0).patient_params is None and schedule.at(1.0).hr_bpm is None


RAMP = """
    name: ramp
    rig: atraumatic
    segments:
      - name: partial
        duration_s: 10
        condition: partial
        hr_bpm: 60
      - name: weak
        duration_s: 10
        condition: {base: partial, overrides: {p_peak_mmHg: 52.5}}
        hr_bpm: 120
        pump_speed_rpm: 5450
        transition: ramp
        ramp_s: 4
        analysis: {start_s: 5, end_s: 10}
"""


def test_ramp_interpolates_heart_rate_speed_and_patient_parameters(tmp_path):
    schedule = Schedule(load_protocol(write(tmp_path, RAMP)))
    start, middle, done = schedule.at(10.0), schedule.at(12.0), schedule.at(14.5)
    assert (start.hr_bpm, start.pump_speed_rpm, p_peak_mmHg(start)) == pytest.approx((60.0, 4450.0, 92.5))
    assert (middle.hr_bpm, middle.pump_speed_rpm, p_peak_mmHg(middle)) == pytest.approx((90.0, 4950.0, 72.5))
    assert (done.hr_bpm, done.pump_speed_rpm, p_peak_mmHg(done)) == pytest.approx((120.0, 5450.0, 52.5))
    assert schedule.ramping(12.0) and not schedule.ramping(14.5) and not schedule.ramping(5.0)
    assert 14.0 in schedule.breakpoints_s
    assert not schedule.at(14.9).in_analysis and schedule.at(15.0).in_analysis


def test_controller_defaults_are_the_thesis_settings(tmp_path):
    protocol = load_protocol(PROTOCOLS / "partial-91.yaml")
    assert protocol.controller.reference_poles.pressure_pole_rad_s == -120.0
    assert protocol.controller.reference_poles.level_poles_rad_s == (-5.0, -5.1, -5.2)


def problem_of(path):
    with pytest.raises(ProtocolError) as caught:
        load_protocol(path)
    return str(caught.value)


GOOD_SEGMENT = """
    name: x
    rig: sota
    segments:
      - name: a
        duration_s: 20
        condition: partial
        hr_bpm: 91
"""


@pytest.mark.parametrize("old, new, line, field, detail", [
    ("    hr_bpm: 91\n", "    hr_bpm: 91\n    colour: red\n", 8, "segments[0].colour", "unknown field"),
    ("hr_bpm: 91", "hr_bpm: 250", 7, "segments[0].hr_bpm", "outside the allowed range 30-220 bpm"),
    ("duration_s: 20", "duration_s: -5", 5, "segments[0].duration_s", "outside the allowed range"),
    ("condition: partial", "condition: {base: partial, overrides: {p_peak_mmHg: 900}}", 6,
     "segments[0].condition.overrides.p_peak_mmHg", "allowed range 0-250"),
    ("rig: sota", "rig: hybrid", 2, "rig", "'sota' or 'atraumatic'"),
    ("condition: partial", "condition: partial\n    transition: ramp\n    ramp_s: 2", 7,
     "segments[0].transition", "nothing to ramp from"),
])
def test_bad_files_name_file_line_field_and_range(tmp_path, old, new, line, field, detail):
    path = write(tmp_path, textwrap.dedent(GOOD_SEGMENT).replace(old, new))
    message = problem_of(path)
    assert message.startswith(f"{path}:{line}: {field}: ")
    assert detail in message
    assert "\n" not in message


def test_bad_yaml_names_its_line(tmp_path):
    path = write(tmp_path, "name: x\nrig: sota\nsegments:\n  - name: [a\n    duration_s: 5\n")
    message = problem_of(path)
    assert message.startswith(f"{path}:5: ") and "invalid YAML" in message


@pytest.mark.parametrize("segment, field, detail", [
    ("condition: partial\n    references: {initial: {p_lv_mmHg: 10, p_ao_mmHg: 80}}\n    hr_bpm: 91",
     "segments[0].condition", "exactly one"),
    ("references: {initial: {p_lv_mmHg: 10, p_ao_mmHg: 80}}", "segments[0].references", "pump_speed_rpm"),
    ("condition: partial\n    hr_bpm: 91\n    analysis: {start_s: 5, end_s: 25}",
     "segments[0].analysis.end_s", "after the segment's end"),
    ("condition: partial\n    hr_bpm: 91\n    analysis: {start_s: 5, end_s: 2}",
     "segments[0].analysis.end_s", "must be after start_s"),
    ("pump_speed_rpm: 4450\n    references:\n      initial: {p_lv_mmHg: 10, p_ao_mmHg: 80}\n"
     "      steps: [{t_s: 2, p_lv_mmHg: 20}, {t_s: 1, p_ao_mmHg: 90}]",
     "segments[0].references.steps[1].t_s", "after the previous step"),
    ("pump_speed_rpm: 4450\n    references: {initial: {p_lv_mmHg: 10, p_ao_mmHg: 80, h_ao_mm: 60}}",
     "segments[0].references.initial.h_ao_mm", "allowed range 25-45 mm"),
    ("condition: {base: partial, overrides: {v_s0_mL: 200, v_pk_mL: 150}}\n    hr_bpm: 91",
     "segments[0].condition.overrides", "must exceed v_s0_mL"),
    ("condition: {base: partial, overrides: {contractility: 2}}\n    hr_bpm: 91",
     "segments[0].condition.overrides.contractility", "unknown patient parameter"),
    ("condition: fulll\n    hr_bpm: 91", "segments[0].condition.base", "not a patient set"),
])
def test_inconsistent_segments_are_rejected_with_the_field(tmp_path, segment, field, detail):
    text = f"name: x\nrig: sota\nsegments:\n  - name: a\n    duration_s: 20\n    {segment}\n"
    message = problem_of(write(tmp_path, text))
    assert f": {field}: " in message and detail in message


def test_several_errors_are_all_reported_on_one_line(tmp_path):
    text = textwrap.dedent(GOOD_SEGMENT).lstrip().replace("hr_bpm: 91", "hr_bpm: 10\n    pump_speed_rpm: 99999")
    error = pytest.raises(ProtocolError, parse_protocol, text, "mem.yaml").value
    assert "\n" not in str(error) and str(error).count("mem.yaml:") == 2
    assert [field for _, field, _ in error.problems] == ["segments[0].hr_bpm", "segments[0].pump_speed_rpm"]
    assert [line for line, _, _ in error.problems] == [7, 8]


def test_missing_file_is_a_protocol_error(tmp_path):
    assert str(tmp_path / "none.yaml") in problem_of(tmp_path / "none.yaml")


def test_controller_and_realism_settings_validate(tmp_path):
    text = textwrap.dedent(GOOD_SEGMENT).lstrip() + textwrap.dedent("""
        controller:
          kind: mimo-ff
          reference_poles: {pressure_pole_rad_s: -70}
          level_law: {kp: 0.8, ki: 0.2}
        realism: {profile: ideal, seed: 42}
    """)
    protocol = parse_protocol(text)
    assert protocol.controller.kind == "mimo-ff"
    assert protocol.controller.reference_poles.pressure_pole_rad_s == -70.0
    assert protocol.controller.reference_poles.level_poles_rad_s == (-5.0, -5.1, -5.2)
    assert protocol.realism.realism().delay_steps == 0 and protocol.realism.seed == 42
    for bad, field in (("kp: 0.8", "controller.level_law.kp"), ("kind: mimo-ff", "controller.kind"),
                       ("profile: ideal", "realism.profile")):
        replacement = {"kp: 0.8": "kp: 3", "kind: mimo-ff": "kind: pid", "profile: ideal": "profile: noisy"}[bad]
        with pytest.raises(ProtocolError, match=rf"<protocol>:\d+: {field}: "):
            parse_protocol(text.replace(bad, replacement))


def test_condition_brings_its_heart_rate_and_speed_and_thesis_rig_realism_loads(tmp_path):
    text = ("name: x\nrig: sota\nrealism: {profile: thesis-rig}\nsegments:\n"
            "  - {name: a, duration_s: 10, condition: exercise}\n  - {name: b, duration_s: 10, condition: full}\n")
    protocol = load_protocol(write(tmp_path, text))
    schedule = Schedule(protocol)
    assert (schedule.at(1.0).hr_bpm, schedule.at(1.0).pump_speed_rpm) == (120.0, 4450.0)
    assert (schedule.at(11.0).hr_bpm, schedule.at(11.0).pump_speed_rpm) == (91.0, 5450.0)
    assert protocol.realism.realism() == REALISM_PROFILES["thesis-rig"]
    bad = write(tmp_path, text.replace("thesis-rig", "perfect"))
    assert "realism.profile" in problem_of(bad) and "thesis-rig" in problem_of(bad)
