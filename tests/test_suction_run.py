"""LV suction in a closed-loop run (issue 13): the step records the patient's suction resistance, the run's metrics
count suction beats per analysis window by the rule of physiology/suction.py, the engine warns with the time, and
`hmcl run --json` shows the count. Hypovolemia at 7000 rpm sucks (its condition file's own target)."""

import json

import numpy as np
import pytest

from app.cli import main
from app.engine.execution.fast import run_fast
from app.engine.execution.loop import SUCTION_WARNING_S
from app.engine.execution.safety import SafetyLimits
from app.engine.physiology.suction import count_suction_beats
from app.engine.protocols.protocol import parse_protocol

PROTOCOL = """name: suction
rig: sota
controller: {{kind: mimo}}
segments:
  - {{name: low-volume, duration_s: {duration_s}, condition: hypovolemia, pump_speed_rpm: {rpm},
      analysis: {{start_s: 1, end_s: {duration_s}}}}}
"""
WIDE_PRESSURE_TRIP = SafetyLimits(pressure_sensor_mmHg=(-300.0, 300.0), pressure_warn_mmHg=(-290.0, 180.0),
                                  pressure_trip_mmHg=(-295.0, 250.0))
"""A suction run's pump-inlet pressure falls below the default −40 mmHg trip and the TruWave's −50 mmHg span: these
limits (a transducer rated for it) let it run on."""


@pytest.fixture(scope="module")
def sucking():
    return run_fast(parse_protocol(PROTOCOL.format(duration_s=25, rpm=7000), "test"), limits=WIDE_PRESSURE_TRIP)


def test_suction_beats_are_counted_per_window_as_the_rows_show(sucking):
    assert sucking.state == "stopped", sucking.fault_cause
    (window,) = sucking.windows
    t = sucking.column("t_s")
    inside = (t >= window["start_s"]) & (t < window["end_s"])
    expected = count_suction_beats(sucking.column("new_beat")[inside] > 0,
                                   sucking.column("suction_r_Pa_s_m3")[inside])
    assert window["metrics"]["suction_beats"] == expected >= 10


def test_suction_is_warned_with_its_time_and_not_every_beat(sucking):
    warnings = [e.to_json() for e in sucking.events if e.kind == "warning" and "suction" in e.message]
    onsets = np.flatnonzero(np.diff((sucking.column("suction_r_Pa_s_m3") > 0).astype(int)) == 1) + 1
    first = sucking.column("t_s")[onsets[0]]
    assert warnings[0]["t_s"] == pytest.approx(first) and f"{first:.2f} s" in warnings[0]["message"]
    assert len(onsets) > len(warnings) >= 2  # one at the first onset, then one per SUCTION_WARNING_S at most
    assert all(b["t_s"] - a["t_s"] >= SUCTION_WARNING_S for a, b in zip(warnings, warnings[1:]))


def test_no_suction_at_the_conditions_usual_speed_and_the_json_shows_the_count(tmp_path, capsys):
    path = tmp_path / "suction.yaml"
    path.write_text(PROTOCOL.format(duration_s=6, rpm=4450))
    assert main(["run", str(path), "--fast", "--json"]) == 0
    (segment,) = json.loads(capsys.readouterr().out)["segments"]
    assert segment["metrics"]["suction_beats"] == 0


def test_deep_suction_trips_the_default_pressure_band():
    """With the supervisor's own limits the pump-inlet pressure of a sucking LV crosses the −40 mmHg trip band:
    the run faults with that cause (the rig's vacuum is not the patient's to use up)."""
    result = run_fast(parse_protocol(PROTOCOL.format(duration_s=6, rpm=7000), "test"))
    assert result.state == "faulted" and result.fault_cause.startswith("process value beyond its trip limit: p_lv")
