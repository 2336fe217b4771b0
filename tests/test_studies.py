"""Studies (issue 17, first part): study files validated like protocols, grid and random designs, patient members
together through the many-patient kernel on every core and closed-loop members on a pool of processes, with the
same rows as one at a time, results as Parquet and JSON."""

import json
import math
import textwrap

import pyarrow.parquet as pq
import pytest

from app.cli import main
from app.engine.protocols.protocol import ProtocolError
from app.studies import runner
from app.studies.runner import run_study
from app.studies.study import load_study, members

PATIENT_GRID = """
name: speeds
kind: patient
condition: hf-partial
duration_s: 8
parameters:
  condition: {values: [hf-partial, hf-full]}
  pump_speed_rpm: {low: 4000, high: 6000, steps: 3}
"""

CLOSED_LOOP = """
name: loop
kind: closed-loop
protocol: short.yaml
parameters:
  pump_speed_rpm: {values: [4000, 5000]}
  seed: {values: [0, 1]}
"""

SHORT_PROTOCOL = """
name: short
rig: sota
segments:
  - {name: steady, duration_s: 3, condition: partial, hr_bpm: 91, analysis: {start_s: 1, end_s: 3}}
"""


def study_file(tmp_path, text, name="study.yaml"):
    path = tmp_path / name
    path.write_text(textwrap.dedent(text).lstrip())
    return path


def test_a_patient_grid_runs_every_combination_and_two_threads_give_the_rows_of_one(tmp_path):
    study, _ = load_study(study_file(tmp_path, PATIENT_GRID))
    assert [(m["condition"], m["pump_speed_rpm"]) for m in members(study)] == [
        (c, s) for c in ("hf-partial", "hf-full") for s in (4000.0, 5000.0, 6000.0)]
    pooled = run_study(study, None, tmp_path / "pool", workers=2)
    serial = run_study(study, None, tmp_path / "one", workers=1)
    assert pooled["completed"] == serial["completed"] == 6 and pooled["failed"] == 0
    rows = pq.read_table(tmp_path / "pool" / "members.parquet")
    assert rows.equals(pq.read_table(tmp_path / "one" / "members.parquet"))  # bit for bit
    table = rows.to_pylist()
    for condition in ("hf-partial", "hf-full"):
        flows = [r["mean_q_pump_L_min"] for r in table if r["condition"] == condition]
        assert flows == sorted(flows) and flows[-1] > flows[0] + 1.0  # the HeartMate 3 pumps more when faster
    summary = json.loads((tmp_path / "pool" / "summary.json").read_text())
    assert summary["outputs"]["pump_speed_rpm"] == {"min": 4000.0, "median": 5000.0, "max": 6000.0}


def test_the_patient_kind_s_chunks_give_the_rows_of_the_single_patient_path(tmp_path, monkeypatch):
    monkeypatch.setattr(runner, "CHUNK_MEMBERS", 4)  # two chunks, the second of two members
    study, _ = load_study(study_file(tmp_path, PATIENT_GRID.replace("duration_s: 8", "duration_s: 10")))
    run_study(study, None, tmp_path / "out")
    rows = pq.read_table(tmp_path / "out" / "members.parquet").to_pylist()
    assert [r["member"] for r in rows] == list(range(6))
    for row, member in zip(rows, members(study)):
        want = runner.patient_member(study, member)  # heart_sim.simulate + summarize, one member
        assert row["error"] is None and set(want) < set(row)
        assert all(math.isclose(row[k], v, rel_tol=1e-12) for k, v in want.items()), (member, row, want)


def test_a_closed_loop_study_sets_the_members_inputs_on_the_protocol(tmp_path):
    study_file(tmp_path, SHORT_PROTOCOL, "short.yaml")
    study, protocol = load_study(study_file(tmp_path, CLOSED_LOOP))
    run_study(study, protocol, tmp_path / "out", workers=1)
    rows = pq.read_table(tmp_path / "out" / "members.parquet").to_pylist()
    assert [(r["pump_speed_rpm"], r["seed"]) for r in rows] == [(4000, 0), (4000, 1), (5000, 0), (5000, 1)]
    assert all(r["state"] == "stopped" and r["error"] is None for r in rows)
    slow, fast = rows[0]["steady.q_pump.mean_L_min"], rows[2]["steady.q_pump.mean_L_min"]
    assert fast > slow + 0.5
    assert rows[0]["steady.p_lv.e_rmse_mmHg"] != rows[1]["steady.p_lv.e_rmse_mmHg"]  # another seed, other noise


def test_a_random_design_is_reproducible_from_its_seed_and_stays_in_its_spans(tmp_path):
    text = """
    name: cohort
    kind: patient
    condition: hf-partial
    duration_s: 8
    design: {kind: random, members: 50, seed: SEED}
    parameters:
      contractility: {low: 0.8, high: 1.2}
      condition: {values: [hf-partial, hf-full]}
    """
    first = members(load_study(study_file(tmp_path, text.replace("SEED", "3")))[0])
    again = members(load_study(study_file(tmp_path, text.replace("SEED", "3")))[0])
    other = members(load_study(study_file(tmp_path, text.replace("SEED", "4")))[0])
    assert first == again != other and len(first) == 50
    assert all(0.8 <= m["contractility"] <= 1.2 for m in first)
    assert {m["condition"] for m in first} == {"hf-partial", "hf-full"}


def test_a_member_that_cannot_run_gets_its_error_and_the_study_goes_on(tmp_path):
    study, _ = load_study(study_file(tmp_path, PATIENT_GRID.replace("duration_s: 8", "duration_s: 3")))
    summary = run_study(study, None, tmp_path / "out", workers=1)
    rows = pq.read_table(tmp_path / "out" / "members.parquet").to_pylist()
    assert summary["failed"] == summary["completed"] == 6
    assert all("complete beats" in r["error"] for r in rows)


@pytest.mark.parametrize("change, words", [
    (("high: 6000", "high: 9500"), ":7: parameters.pump_speed_rpm: parameter 'pump_speed_rpm': 9500 rpm is outside "
                                   "the allowed range 0-9000 rpm"),
    (("high: 6000", "high: 3000"), ":7: parameters.pump_speed_rpm.span: high 3000 is below low 4000"),
    (("pump_speed_rpm:", "volume:"), ":7: parameters.volume: parameter 'volume' is unknown"),
    (("pump_speed_rpm: {low: 4000, high: 6000, steps: 3}", "controller: {values: [mimo]}"),
     ":7: parameters.controller: parameter 'controller' needs a closed-loop study"),
    (("condition: hf-partial\n", "condition: hf-partial\nprotocol: partial-91\n"), "no protocol"),
])
def test_a_bad_study_file_names_file_line_and_field(tmp_path, change, words):
    path = study_file(tmp_path, PATIENT_GRID.replace(*change, 1))
    with pytest.raises(ProtocolError) as error:
        load_study(path)
    assert str(error.value).startswith(str(path)) and words in str(error.value), str(error.value)


def test_the_cli_runs_a_study_and_refuses_a_bad_file_with_one_line(tmp_path, capsys):
    good = study_file(tmp_path, PATIENT_GRID)
    assert main(["study", str(good), "--out", str(tmp_path / "out"), "--workers", "1", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["completed"] == 6
    bad = study_file(tmp_path, PATIENT_GRID.replace("kind: patient", "kind: sweep"), "bad.yaml")
    assert main(["study", str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "bad.yaml:2: kind" in err[0]


def test_a_short_study_runs_in_this_process_without_a_pool(tmp_path, monkeypatch):
    import multiprocessing

    def no_pool(*args, **kwargs):
        raise AssertionError("a pool was started for a study shorter than POOL_WORTH_S")

    monkeypatch.setattr(multiprocessing.get_context("spawn"), "Pool", no_pool)
    study, _ = load_study(study_file(tmp_path, PATIENT_GRID))
    assert run_study(study, None, tmp_path / "out", workers=2)["completed"] == 6


def test_a_member_failing_after_the_first_batch_keeps_its_error(tmp_path, monkeypatch):
    monkeypatch.setattr(runner, "BATCH_ROWS", 1)  # the first member alone fixes the columns' types
    text = PATIENT_GRID.replace("  condition: {values: [hf-partial, hf-full]}\n", "").replace(
        "pump_speed_rpm: {low: 4000, high: 6000, steps: 3}", "hr_bpm: {values: [91, 30]}")
    study, _ = load_study(study_file(tmp_path, text))
    summary = run_study(study, None, tmp_path / "out", workers=1)  # 8 s at 30 bpm: too few beats
    rows = pq.read_table(tmp_path / "out" / "members.parquet").to_pylist()
    assert summary["failed"] == 1 and rows[0]["error"] is None and "complete beats" in rows[1]["error"]
    assert rows[1]["mean_q_pump_L_min"] is None and rows[0]["mean_q_pump_L_min"] > 0


def test_progress_reports_done_failed_rate_and_eta_after_each_chunk(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(runner, "CHUNK_MEMBERS", 1)  # a chunk per member: a report after each
    text = PATIENT_GRID.replace("  condition: {values: [hf-partial, hf-full]}\n", "").replace(
        "pump_speed_rpm: {low: 4000, high: 6000, steps: 3}", "hr_bpm: {values: [91, 30, 100, 120]}")
    study, _ = load_study(study_file(tmp_path, text))
    seen = []
    run_study(study, None, tmp_path / "out", workers=1, progress=seen.append)
    assert [p.done for p in seen] == [1, 2, 3, 4] and {p.total for p in seen} == {4}
    assert [p.failed for p in seen] == [0, 1, 1, 1]  # 8 s at 30 bpm: too few beats
    assert all(p.members_per_s > 0 and p.eta_s >= 0 for p in seen) and seen[-1].eta_s == 0
    assert seen[-1].members_per_s == pytest.approx(4 / seen[-1].elapsed_s)
    assert main(["study", str(tmp_path / "study.yaml"), "--out", str(tmp_path / "cli"), "--workers", "1"]) == 0
    lines = capsys.readouterr().err.strip().splitlines()  # not a terminal: plain lines, the last at the end
    assert lines[-1].startswith("study: 4/4 members (1 failed), ") and "members/s, eta 0 s" in lines[-1]


def test_a_cancel_landing_between_a_chunk_s_end_and_its_count_keeps_the_counts_equal_to_the_rows(tmp_path, monkeypatch):
    """Ctrl-C (SIGINT) is raised at Python's next check after the kernel returns: here at the entry of the meter's
    count of the second chunk, whose rows are already kept. The summary counts what the file holds."""
    monkeypatch.setattr(runner, "CHUNK_MEMBERS", 2)
    calls, add = [], runner.ProgressMeter.add

    def interrupted_add(meter, rows):
        calls.append(len(rows))
        if len(calls) == 2:
            raise KeyboardInterrupt
        add(meter, rows)

    monkeypatch.setattr(runner.ProgressMeter, "add", interrupted_add)
    study, _ = load_study(study_file(tmp_path, PATIENT_GRID))
    summary = run_study(study, None, tmp_path / "out", workers=1)
    rows = pq.read_table(tmp_path / "out" / "members.parquet").to_pylist()
    assert summary["cancelled"] and summary["completed"] == len(rows) == 4
    assert [row["member"] for row in rows] == [0, 1, 2, 3]
