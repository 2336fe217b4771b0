"""Compiling the step's kernels on both cores at the first start of a software version.

On a fresh numba cache the step kernels take ~25 s of CPU to compile, one function after another (measured:
112 compilations, none above 2 s; the time is numba's per-function typing and lowering, not LLVM). Numba
caches each function on disk and a caller's compilation loads a callee it finds there, so the work splits in
two: a second process compiles the program's kernels (`compile_step_kernels`: patient, controller,
references, and the set-up that settles the patient, which runs the same patient kernel) while this one compiles
the plant's (`compile_plant_kernels`: the simulated rig, the metrics, the supervisor's checks for its Python
calls); then this one compiles the step itself (`period.sim_periods`, the first run), which finds the models
cached and compiles the thin layers it inlines. Measured on a quiet machine (numba's compile events, fresh cache):
with the settling in the plant half, both halves compiled the patient kernel at once (67 compilations there,
18.5 s for the halves); the step then took 10.7 s without its inlined layers, 14.4 s with them.
`benchmarks/cold_start.py` measures the effect.

Each function runs its kernels once on scratch state, with the argument types a run gives them.
"""

import multiprocessing

import numpy as np

from app.engine import frames as F
from app.engine.execution.program import NO_EXPLICIT_REFERENCES, PROGRAM_SIGNALS, program_step
from app.engine.execution.program_state import ProgramState, gains_for
from app.engine.execution.run_metrics import RunMetrics
from app.engine.execution.safety import SafetySupervisor
from app.engine.execution.step import telemetry_signals
from app.engine.limits import ENGINE_STEP_S
from app.engine.physiology.patient_params import load_patient_set
from app.engine.plant.rig_params import rig_for_design
from app.engine.plant.simulated import SimulatedRig
from app.engine.protocols.protocol import ControllerSettings

WARM_UP_DESIGN = "atraumatic"


def _program_state() -> ProgramState:
    """A MIMO program's state on the warm-up design, at rest."""
    rig = rig_for_design(WARM_UP_DESIGN)
    settings = ControllerSettings()
    return ProgramState(WARM_UP_DESIGN, "mimo", gains_for(settings, rig, "mimo"), rig, settings.reference_poles)


def compile_step_kernels() -> None:
    """The program's kernels: patient, controller (every controller: the kind is a run-time argument), references,
    and the set-up that settles the patient with the HeartMate 3 (it runs the same patient kernel)."""
    state = _program_state()
    rig = state.rig_nominal
    patient_set = load_patient_set("partial")
    params = patient_set.kernel_params()
    sensors = np.zeros(F.N_SENSORS)
    sensors[F.S_P_LV] = sensors[F.S_P_AO] = 1.1e5
    setpoints = (state.kind, state.design_code, state.gains, rig, True, params, 91.0, 70.0,
                 NO_EXPLICIT_REFERENCES, 0.0, 0.0, ENGINE_STEP_S)
    row = np.zeros(len(telemetry_signals(PROGRAM_SIGNALS)))
    program_step(setpoints, sensors, *state.arrays, np.zeros(F.N_ACTUATORS), row[len(row) - len(PROGRAM_SIGNALS):])
    state.start_patient(patient_set, params, 91.0, 4450.0, settle_beats=1)
    state.prepare_set_points(params, 91.0, 5000.0, True)


def compile_plant_kernels() -> None:
    """The simulated rig's, the metrics' and the supervisor's own kernels (the latter for Python's calls: the step
    inlines them)."""
    rig = rig_for_design(WARM_UP_DESIGN)
    SimulatedRig(WARM_UP_DESIGN)
    metrics = RunMetrics(WARM_UP_DESIGN, ENGINE_STEP_S, ["warm-up"], rig.level_target_m)
    metrics.feed(np.zeros((4, len(telemetry_signals(PROGRAM_SIGNALS)))))
    metrics.close()
    SafetySupervisor().warm_up()


def _compile_step_kernels_in_child(initializer, initargs) -> None:
    if initializer is not None:
        initializer(*initargs)
    compile_step_kernels()


def compile_in_parallel(initializer=None, initargs=()) -> None:
    """compile_step_kernels in a second process while this one runs compile_plant_kernels; wait for both.
    initializer(*initargs) runs first in the second process (e.g. one that ends it with its parent)."""
    other = multiprocessing.get_context("spawn").Process(target=_compile_step_kernels_in_child,
                                                         args=(initializer, initargs), name="hmcl-compile",
                                                         daemon=True)
    other.start()
    try:
        compile_plant_kernels()
    finally:
        other.join()
