"""One step, one truth (issue 12): the unpaced compiled chunk and the engine's per-period step are the same step.

Every protocol of protocols/ on both designs: `fast.run_fast` (the chunks of `hmcl run --fast` and pre-flight)
against `loop.Engine` stepping a SimDriver once per period from Python (what the engine process runs for
`--driver sim`), same seed: the same telemetry rows to 1e-9 relative (the timing columns aside), the same
metrics, the same end. Plus the recorded run of the real engine process for one protocol.
"""

import json
from pathlib import Path

import numpy as np
import pytest

from app.cli import main
from app.cli.run import RUN_FAILED_EXIT
from app.drivers.sim import SimDriver
from app.engine.execution.fast import run_fast
from app.engine.execution.loop import Engine
from app.engine.execution.program import ProtocolProgram
from app.engine.execution.safety import SafetySupervisor
from app.engine.execution.program import PROGRAM_SIGNALS
from app.engine.execution.step import E_EXEC, E_LATE, telemetry_signals
from app.engine.limits import ENGINE_STEP_S
from app.engine.protocols.protocol import load_protocol
from app.runtime.manager import RunManager
from app.store.recording import open_recording

PROTOCOLS = sorted((Path(__file__).resolve().parent.parent / "protocols").glob("*.yaml"))
TIMING_COLUMNS = [E_EXEC, E_LATE]
"""exec_s and late_s measure the computer, not the simulation: left out of the comparison."""


class _Rows:
    """A telemetry sink that keeps every row."""

    def __init__(self) -> None:
        self.rows: list[np.ndarray] = []

    def write(self, row: np.ndarray) -> None:
        self.rows.append(row.copy())

    def write_block(self, rows: np.ndarray) -> None:
        self.rows.extend(rows.copy())


class _AsHardware:
    """The sim driver seen as hardware: read and write only, so the engine takes its path for a real rig (the
    compiled step between the driver's read and write calls) instead of the simulated rig's one-period kernel."""

    def __init__(self, driver: SimDriver) -> None:
        self.read, self.write, self.safe_state = driver.read, driver.write, driver.safe_state


def per_period_rows(protocol, design: str, as_hardware: bool = False) -> tuple[np.ndarray, str]:
    """The protocol stepped once per period from Python on the sim driver, as the engine process does."""
    program = ProtocolProgram(protocol, design)
    driver = SimDriver(design=design, seed=program.seed, realism=program.realism)
    driver.plant[:] = program.initial_plant_state()
    if as_hardware:
        driver = _AsHardware(driver)
    sink = _Rows()
    report = Engine(driver, program, SafetySupervisor(), sink, ENGINE_STEP_S).run(paced=False)
    return np.array(sink.rows), report.state.value


def fast_signals() -> tuple:
    """The telemetry schema of a protocol run."""
    return telemetry_signals(PROGRAM_SIGNALS)


def _simulation(rows: np.ndarray) -> np.ndarray:
    return np.delete(rows, TIMING_COLUMNS, axis=1)


@pytest.mark.parametrize("design", ["sota", "atraumatic"])
@pytest.mark.parametrize("path", PROTOCOLS, ids=lambda p: p.stem)
def test_chunked_and_per_period_steps_give_the_same_rows(path, design):
    protocol = load_protocol(path)
    fast = run_fast(protocol, design)
    stepped, state = per_period_rows(protocol, design)
    assert state == fast.state
    assert fast.rows.shape == stepped.shape
    np.testing.assert_allclose(_simulation(fast.rows), _simulation(stepped), rtol=1e-9, atol=0.0, equal_nan=True)
    assert fast.rows[-1, 0] == pytest.approx(protocol.duration_s - ENGINE_STEP_S) or fast.state == "faulted"


@pytest.mark.parametrize("design", ["sota", "atraumatic"])
def test_the_hardware_path_runs_the_same_step(design):
    """The engine's path for any other driver (read, engine_step, write as three calls) gives the same rows."""
    protocol = load_protocol(PROTOCOLS[0].parent / "partial-to-full-step.yaml")
    fast = run_fast(protocol, design)
    stepped, state = per_period_rows(protocol, design, as_hardware=True)
    assert state == fast.state == "stopped"
    np.testing.assert_allclose(_simulation(fast.rows), _simulation(stepped), rtol=1e-9, atol=0.0, equal_nan=True)


def test_the_engine_process_records_the_rows_of_the_fast_run(tmp_path):
    """`hmcl run --driver sim` (engine process, recording, run record) against `hmcl run --fast`: same rows,
    same metrics, same end."""
    path = Path(__file__).resolve().parent.parent / "protocols" / "partial-to-full-step.yaml"
    manager = RunManager(tmp_path)
    try:
        run_id = manager.start(path.read_text(), source=str(path), design="atraumatic", paced=False)
        assert manager.wait(run_id, 120)
        names = [name for name, _ in fast_signals()]
        recorded = np.concatenate(list(open_recording(manager.recording_dir(run_id)).iter_chunks(names)))
        windows = manager.segment_metrics(run_id)
        state = manager.store.run(run_id).state.value
    finally:
        manager.close()
    fast = run_fast(load_protocol(path), "atraumatic")
    assert state == fast.state == "stopped"
    assert [w["name"] for w in windows] == [w["name"] for w in fast.windows]
    for got, expected in zip(windows, fast.windows):
        for key in ("p_lv", "p_ao"):
            for metric in ("e_rmse_mmHg", "e_star_rmse_mmHg", "e_max_mmHg"):
                assert got["metrics"][key][metric] == pytest.approx(expected["metrics"][key][metric], rel=1e-9)
    np.testing.assert_allclose(_simulation(recorded), _simulation(fast.rows), rtol=1e-9, equal_nan=True)


def test_fast_json_carries_the_end_state_and_the_fault_cause(capsys):
    """The atraumatic design cannot follow decoupling-steps' level steps: the supervisor trips on a level, and
    `hmcl run --fast --json` says so as the engine path would, with no level beyond the reservoir."""
    path = Path(__file__).resolve().parent.parent / "protocols" / "decoupling-steps.yaml"
    assert main(["run", str(path), "--design", "atraumatic", "--controller", "mimo", "--fast", "--json"]) == \
        RUN_FAILED_EXIT  # issue 15: a faulted run exits non-zero, its JSON still printed
    summary = json.loads(capsys.readouterr().out)
    assert summary["state"] == "faulted"
    assert summary["fault_cause"].startswith("process value beyond its trip limit: h_")
    assert summary["rig_edges"] == []
    assert main(["run", str(PROTOCOLS[0].parent / "partial-91.yaml"), "--fast", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["state"] == "stopped" and summary["fault_cause"] is None


@pytest.mark.parametrize("design", ["sota", "atraumatic"])
def test_reference_filters_start_from_the_measured_pressures(design):
    """decoupling-steps (explicit references): G_c starts at rest at the first measured pressures, so e* stays
    within the few mmHg of tracking, not the distance from 0 Pa (760 mmHg before)."""
    result = run_fast(load_protocol(Path(__file__).resolve().parent.parent / "protocols" / "decoupling-steps.yaml"),
                      design, "mimo")
    for window in result.windows:
        for key in ("p_lv", "p_ao"):
            assert window["metrics"][key]["e_star_max_mmHg"] <= 10.0
