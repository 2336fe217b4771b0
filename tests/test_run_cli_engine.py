"""`hmcl run --driver sim`: the engine runtime records the run and prints its id, metrics and timing health."""

import json

from app.cli import main
from app.cli.run import RUN_FAILED_EXIT
from app.runtime.manager import RunManager
from app.store.db import RunStore

PROTOCOL = """
name: cli-engine
description: partial support, 91 bpm, short
rig: sota
controller: {kind: mimo}
realism: {profile: default, seed: 1}
segments:
  - name: steady
    duration_s: 3
    condition: partial
    hr_bpm: 91
    analysis: {start_s: 1, end_s: 3}
"""


def test_engine_run_is_recorded_and_printed_as_json(tmp_path, capsys):
    protocol = tmp_path / "p.yaml"
    protocol.write_text(PROTOCOL)
    assert main(["run", str(protocol), "--driver", "sim", "--data-dir", str(tmp_path / "data"), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["state"] == "stopped" and out["design"] == "sota" and out["controller"] == "mimo"
    (segment,) = out["segments"]
    assert segment["name"] == "steady" and set(segment["metrics"]) >= {"p_lv", "p_ao", "h_ao", "q_pump", "q_back",
                                                                       "saturated_fraction"}
    assert out["timing"]["steps"] > 0 and "p99_us" in out["timing"]["execution"]
    with RunStore(tmp_path / "data" / "hmcl.sqlite") as store:
        assert store.run(out["run_id"]).operator == "cli"


def test_bad_driver_is_a_one_line_error(tmp_path, capsys):
    protocol = tmp_path / "p.yaml"
    protocol.write_text(PROTOCOL)
    assert main(["run", str(protocol), "--driver", "serial:/dev/tty0", "--data-dir", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "driver 'serial:/dev/tty0' is unknown (allowed: sim, udp://HOST:PORT)" in err[0]
    assert not (tmp_path / "hmcl.sqlite").exists()


def test_a_faulted_run_exits_non_zero(tmp_path, capsys, monkeypatch):
    """Issue 15 item 13: `hmcl run` exited 0 for a faulted run."""
    protocol = tmp_path / "p.yaml"
    protocol.write_text(PROTOCOL)
    start = RunManager.start
    monkeypatch.setattr(RunManager, "start", lambda self, *a, **k: start(self, *a, faults=("p_lv_Pa:nan@1.0",), **k))
    assert main(["run", str(protocol), "--driver", "sim", "--data-dir", str(tmp_path / "data"), "--json"]) == \
        RUN_FAILED_EXIT != 0
    out = json.loads(capsys.readouterr().out)
    assert out["state"] == "faulted" and "NaN" in out["fault_cause"]
