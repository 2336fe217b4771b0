"""A full disk never wedges the run manager: the fault is latched with its real cause and survives a restart,
the engine goes safe, E-stop, abort and acknowledge keep working, the next run starts once space is back
(issue 15, item 2)."""

import os
import signal
import sqlite3
import subprocess

import pytest

from api_support import TOLERANT
from app.engine.execution.run_state import RunState
from app.runtime.manager import MIB, FaultLatched, FreeSpace, RunManager, StorageFull
from test_runtime import protocol, wait_for_state

FULL = "database or disk is full"


def refuse(*_, **__):
    raise sqlite3.OperationalError(FULL)


def test_a_store_that_refuses_writes_mid_run_faults_it_and_nothing_wedges(tmp_path, monkeypatch):
    manager = RunManager(tmp_path, policy=TOLERANT)
    run_id = manager.start(protocol(60), paced=True)
    wait_for_state(manager, {"running"})
    with monkeypatch.context() as full:
        full.setattr(manager.store, "log_event", refuse)
        full.setattr(manager.store, "set_state", refuse)
        full.setattr(manager.store, "create_run", refuse)
        manager.estop("viewer jo")  # its note cannot be written: the monitor must live on
        assert manager.wait(run_id, 60), "the run never ended"
        assert manager.reader().status()["state"] == "faulted"
        assert FULL in manager.latched_fault["cause"] or "E-stop" in manager.latched_fault["cause"]
        assert manager.system_state()["storage"]["unwritten_events"] > 0
        manager.acknowledge("operator kim")
        with pytest.raises(StorageFull, match="refuses writes"):
            manager.start(protocol(2), paced=False)
    # space is back: the waiting events are written in order, the next run starts without a restart
    run_2 = manager.start(protocol(2), paced=False)
    assert manager.wait(run_2, 120) and manager.store.run(run_2).state is RunState.STOPPED
    record = manager.store.run(run_id)
    assert record.state is RunState.FAULTED and record.fault_cause
    assert any("viewer jo" in e.message for e in manager.store.events(run_id, kind="estop"))
    manager.close()


def test_the_latched_cause_survives_a_restart(tmp_path, monkeypatch):
    manager = RunManager(tmp_path, policy=TOLERANT)
    run_id = manager.start(protocol(60), paced=True)
    wait_for_state(manager, {"running"})
    monkeypatch.setattr(manager.store, "log_event", refuse)
    monkeypatch.setattr(manager.store, "set_state", refuse)
    os.kill(manager.reader().engine_pid, signal.SIGKILL)  # the engine dies while nothing can be written
    assert manager.wait(run_id, 60)
    cause = manager.latched_fault["cause"]
    assert "killed by SIGKILL" in cause
    manager.store.close()
    with sqlite3.connect(tmp_path / "hmcl.sqlite") as db:  # as if this process had died: the run has no owner
        db.execute("UPDATE runs SET owner_token='ended' WHERE id=?", (run_id,))
    restarted = RunManager(tmp_path, policy=TOLERANT)
    try:
        record = restarted.store.run(run_id)
        assert restarted.latched_fault["cause"] == cause
        assert record.state is RunState.FAULTED and record.fault_cause == cause
        with pytest.raises(FaultLatched, match="killed by SIGKILL"):
            restarted.start(protocol(2), paced=False)
    finally:
        restarted.close()


def test_too_little_free_space_refuses_a_run_with_the_figures(tmp_path, monkeypatch):
    manager = RunManager(tmp_path, policy=TOLERANT, free_space=FreeSpace(start_bytes=100 * MIB, run_bytes=10 * MIB))
    monkeypatch.setattr(manager, "free_bytes", lambda: 42 * MIB)
    with pytest.raises(StorageFull, match=r"42\.0 MiB free; a run needs at least 100 MiB"):
        manager.start(protocol(2), paced=False)
    manager.close()


def test_free_space_running_low_faults_the_run_and_keeps_its_data(tmp_path, monkeypatch):
    manager = RunManager(tmp_path, policy=TOLERANT, free_space=FreeSpace(start_bytes=0, run_bytes=10 * MIB))
    run_id = manager.start(protocol(60), paced=True)
    wait_for_state(manager, {"running"})
    monkeypatch.setattr(manager, "free_bytes", lambda: 9 * MIB)
    assert manager.wait(run_id, 60)
    record = manager.store.run(run_id)
    assert record.state is RunState.FAULTED and "9.0 MiB free" in record.fault_cause
    assert manager.latched_fault["cause"] == record.fault_cause
    manager.close()


@pytest.fixture()
def tiny_tmpfs(tmp_path):
    """A 4 MiB tmpfs (needs root and mount(8)); skipped where mounting is not allowed."""
    mount = tmp_path / "tiny"
    mount.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=4m", "tmpfs", str(mount)], capture_output=True).returncode:
        pytest.skip("cannot mount a tmpfs here (the injected-ENOSPC tests above cover the same paths)")
    yield mount
    subprocess.run(["umount", "-l", str(mount)], check=False)


def test_a_run_on_a_4_mib_tmpfs_faults_with_its_cause_and_the_next_starts_once_space_is_back(tiny_tmpfs):
    """The review's reproduction: partial-91 on a 4 MB tmpfs wedged the server in about 16 s."""
    manager = RunManager(tiny_tmpfs, policy=TOLERANT, free_space=FreeSpace(start_bytes=MIB, run_bytes=0))
    run_id = manager.start(protocol(60), paced=True)
    assert manager.wait(run_id, 90), "the run never ended on a full disk"
    cause = manager.latched_fault["cause"]
    assert "full" in cause or "No space" in cause, cause
    assert manager.system_state()["engine"] == "faulted"
    manager.acknowledge("operator lee")
    subprocess.run(["mount", "-o", "remount,size=64m", str(tiny_tmpfs)], check=True)  # space is back
    run_2 = manager.start(protocol(2), paced=False)
    assert manager.wait(run_2, 120)
    assert manager.store.run(run_id).state is RunState.FAULTED
    manager.close()
