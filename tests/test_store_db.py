"""Run store: provenance of a run, its state machine and events, crash recovery, schema version, threads."""

import hashlib
import os
import sqlite3
import stat
import subprocess
import sys
import threading
import time
from datetime import datetime, timedelta, timezone

import pytest

from app import __version__
from app.engine.execution.run_state import IllegalTransition, RunState
from app.engine.execution.documents import EngineWarning, Parameter
from app.store.db import SCHEMA_VERSION, RunStore

PROTOCOL = "name: partial-support\nsegments:\n  - {duration_s: 20, hr_bpm: 91, speed_rpm: 5200}\n"


def _create(store: RunStore) -> str:
    return store.create_run(protocol_name="partial-support", protocol_revision="3", protocol_text=PROTOCOL,
                            settings={"controller": "mimo-fl", "poles_rad_s": [-120.0, -5.0]},
                            rig_design="gear-pump", driver="sim", operator="ada")


def test_a_run_records_its_provenance(tmp_path):
    with RunStore(tmp_path / "runs.sqlite") as store:
        run = store.run(_create(store))
    assert run.state is RunState.IDLE
    assert run.protocol_sha256 == hashlib.sha256(PROTOCOL.encode()).hexdigest()
    assert run.protocol_text == PROTOCOL and run.protocol_revision == "3"
    assert run.settings == {"controller": "mimo-fl", "poles_rad_s": [-120.0, -5.0]}
    assert (run.rig_design, run.driver, run.operator, run.software_version) == ("gear-pump", "sim", "ada",
                                                                               __version__)
    created = datetime.fromisoformat(run.created_utc)
    assert created.utcoffset() == timedelta(0)
    assert abs(datetime.now(timezone.utc) - created) < timedelta(seconds=10)
    assert run.started_utc is None and run.ended_utc is None and run.fault_cause is None


def test_run_list_filters_by_state_protocol_and_time_in_the_database(tmp_path):
    """Filters apply before the limit: the one matching run is found behind many newer ones."""
    with RunStore(tmp_path / "runs.sqlite") as store:
        old = store.create_run(protocol_name="full-91", protocol_revision="1", protocol_text=PROTOCOL, settings={},
                               rig_design="sota", driver="sim", operator="ada")
        newer = [_create(store) for _ in range(5)]
        store.set_state(newer[0], RunState.RUNNING, source="test")
        assert [r.id for r in store.runs(protocol="full-91", limit=2)] == [old]
        assert [r.id for r in store.runs(state="running")] == [newer[0]]
        created = datetime.fromisoformat(store.run(old).created_utc)
        in_new_york = timezone(timedelta(hours=-5))
        everything = store.runs()
        up_to_old = [r.id for r in everything if datetime.fromisoformat(r.created_utc) <= created]
        assert old in up_to_old and [r.id for r in store.runs(created_to=created.astimezone(in_new_york))] == up_to_old
        assert [r.id for r in store.runs(created_from=created)] == [r.id for r in everything]
        assert store.runs(created_from=created + timedelta(days=1)) == []


def test_state_changes_follow_the_state_machine_and_are_logged(tmp_path):
    with RunStore(tmp_path / "runs.sqlite") as store:
        run_id = _create(store)
        store.set_state(run_id, RunState.RUNNING, source="engine", t_s=0.0)
        store.log_event(run_id, Parameter(source="api:ada", t_s=4.5, name="hr_bpm", old=91.0, new=120.0,
                                          command_id="c0ffee"))
        store.set_state(run_id, "stopping", source="operator", t_s=10.0)
        store.set_state(run_id, RunState.STOPPED, source="engine", t_s=10.2)
        with pytest.raises(IllegalTransition):
            store.set_state(run_id, RunState.RUNNING, source="engine")
        run = store.run(run_id)
        events = store.events(run_id)
    assert run.state is RunState.STOPPED
    assert datetime.fromisoformat(run.created_utc) <= datetime.fromisoformat(run.started_utc) \
        <= datetime.fromisoformat(run.ended_utc)
    assert [(e.kind, e.old, e.new, e.t_s) for e in events] == [
        ("state", "idle", "running", 0.0), ("parameter", 91.0, 120.0, 4.5),
        ("state", "running", "stopping", 10.0), ("state", "stopping", "stopped", 10.2)]
    assert events[1].document == Parameter(run_id=run_id, source="api:ada", t_s=4.5, name="hr_bpm", old=91.0,
                                           new=120.0, command_id="c0ffee")
    assert events[1].source == "api:ada" and events[1].message == "hr_bpm" and events[1].command_id == "c0ffee"


def test_a_fault_keeps_its_cause_and_bad_events_are_refused(tmp_path):
    with RunStore(tmp_path / "runs.sqlite") as store:
        run_id = _create(store)
        store.set_state(run_id, RunState.RUNNING, source="engine")
        store.set_state(run_id, RunState.FAULTED, source="safety", t_s=3.25, fault_cause="p_lv_Pa is NaN")
        with pytest.raises(ValueError, match="run document"):
            store.log_event(run_id, {"kind": "gossip", "source": "x"})
        with pytest.raises(KeyError):
            store.set_state("no-such-run", RunState.RUNNING, source="engine")
        run = store.run(run_id)
        assert store.events(run_id, kind="state")[-1].document.fault_cause == "p_lv_Pa is NaN"
    assert run.state is RunState.FAULTED and run.fault_cause == "p_lv_Pa is NaN" and run.ended_utc


_CHILD = """
import sys
from app.store.db import RunStore
store = RunStore(sys.argv[1])
run_id = store.create_run(protocol_name="p", protocol_revision="1", protocol_text="x", settings={},
                          rig_design="gear-pump", driver="sim", operator="ci")
store.set_state(run_id, "running", source="engine")
idle_id = store.create_run(protocol_name="p", protocol_revision="1", protocol_text="x", settings={},
                           rig_design="gear-pump", driver="sim", operator="ci")
print(run_id, idle_id)
"""


def test_runs_left_open_by_a_dead_process_are_aborted_on_reopen_but_live_ones_are_not(tmp_path):
    path = tmp_path / "runs.sqlite"
    with RunStore(path) as store:
        live_id = _create(store)
        store.set_state(live_id, RunState.RUNNING, source="engine")
        done = subprocess.run([sys.executable, "-c", _CHILD, str(path)], capture_output=True, text=True,
                              timeout=60, check=True)
        dead_running, dead_idle = done.stdout.split()
        # A second store in this (living) process: the child's runs are aborted, ours is not.
        with RunStore(path) as reopened:
            assert set(reopened.recovered) == {dead_running, dead_idle}
            assert reopened.run(live_id).state is RunState.RUNNING
            aborted = reopened.run(dead_running)
            last = reopened.events(dead_running)[-1]
        assert aborted.state is RunState.ABORTED and "ended while the run was running" in aborted.fault_cause
        assert (last.kind, last.old, last.new, last.source) == ("state", "running", "aborted", "store")
        assert RunStore(path).recovered == ()


def test_schema_is_versioned_and_a_newer_file_is_refused(tmp_path):
    path = tmp_path / "runs.sqlite"
    RunStore(path).close()
    conn = sqlite3.connect(path)
    assert conn.execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION
    assert conn.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    conn.execute(f"PRAGMA user_version={SCHEMA_VERSION + 1}")
    conn.close()
    with pytest.raises(RuntimeError, match="schema version"):
        RunStore(path)


def test_one_writer_thread_and_reader_threads_share_the_store(tmp_path):
    with RunStore(tmp_path / "runs.sqlite") as store:
        run_id = _create(store)
        errors, seen = [], []
        n_events = 300

        def writer():
            for k in range(n_events):
                store.log_event(run_id, EngineWarning(source="safety", t_s=k * 0.5e-3, message=f"#{k}"))

        def reader():
            try:
                last = 0
                while last < n_events:
                    count = len(store.events(run_id, kind="warning"))
                    assert count >= last
                    last = count
                seen.append(last)
            except Exception as error:  # surfaced by the assertion below
                errors.append(error)

        threads = [threading.Thread(target=writer)] + [threading.Thread(target=reader) for _ in range(3)]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join(timeout=60)
        assert not errors and seen == [n_events] * 3
        assert [e.message for e in store.events(run_id)] == [f"#{k}" for k in range(n_events)]


def _open_files_on(path) -> int:
    """Descriptors of this process open on the database file or its -wal/-shm companions."""
    count = 0
    for fd in os.listdir("/proc/self/fd"):
        try:
            count += os.readlink(f"/proc/self/fd/{fd}").startswith(str(path))
        except OSError:
            pass
    return count


def test_connections_of_ended_threads_are_closed(tmp_path):
    """Issue 15 item 9: one connection per thread that ever touched the file, never closed (EMFILE by evening)."""
    path = tmp_path / "runs.sqlite"
    with RunStore(path) as store:
        store.runs()
        baseline = _open_files_on(path)
        for wave in range(10):  # 1000 requests from 100 threads, 10 alive at a time
            threads = [threading.Thread(target=lambda: [store.runs() for _ in range(10)]) for _ in range(10)]
            for thread in threads:
                thread.start()
            for thread in threads:
                thread.join()
        threading.Thread(target=store.runs).start()  # a new thread's first use sweeps the ended ones
        time.sleep(0.2)
        assert store.open_connections <= 2
        # SQLite defers closing a descriptor while another connection of the process holds a POSIX lock on the
        # file, so a few closed ones linger; unswept, the 100 threads' connections held ~300 (db, -wal, -shm each)
        assert _open_files_on(path) <= baseline + 30


def test_data_files_are_private(tmp_path):
    """Issue 15 item 13: the SQLite files were mode 0644."""
    path = tmp_path / "runs.sqlite"
    with RunStore(path) as store:
        store.create_run(protocol_name="p", protocol_revision="1", protocol_text="x", settings={}, rig_design="sota",
                         driver="sim", operator="t")
        for file in tmp_path.glob("runs.sqlite*"):
            assert stat.S_IMODE(file.stat().st_mode) == 0o600, file
