"""Engine set-up cost: what a fresh engine process does between building its program and its first step.

app/runtime/engine_process.py does this work before it opens the driver, so that a UDP target does not wait it
out in its watchdog's safe state. Prints, in a fresh process (numba's cache warm after the first run), the time
of: the safety supervisor, its first check (kernel load), the engine's step kernel (Engine.warm_up: loaded, or
compiled on a cold cache) and gc.collect.

    python3 benchmarks/engine_setup.py
"""

import gc
import time
from pathlib import Path

import numpy as np

from app.drivers.sim import SimDriver
from app.engine import frames as F
from app.engine.execution.loop import Engine
from app.engine.execution.program import ProtocolProgram
from app.engine.execution.safety import SafetySupervisor
from app.engine.limits import ENGINE_STEP_S
from app.engine.plant import rig
from app.engine.protocols.protocol import parse_protocol

PROTOCOL = Path(__file__).resolve().parents[1] / "protocols" / "partial-91.yaml"


def main() -> None:
    program = ProtocolProgram(parse_protocol(PROTOCOL.read_text(), PROTOCOL.name), "sota", "mimo", 0)
    plant = program.initial_plant_state()
    sensors = np.zeros(F.N_SENSORS)
    for sensor, state in ((F.S_P_LV, rig.I_P_LV), (F.S_P_AO, rig.I_P_AO), (F.S_H_LV, rig.I_H_LV),
                          (F.S_H_AO, rig.I_H_AO), (F.S_Q_PUMP, rig.I_Q_P)):
        sensors[sensor] = plant[state]
    marks = [time.perf_counter()]
    supervisor = SafetySupervisor()
    marks.append(time.perf_counter())
    supervisor.check(0.0, sensors, F.ALL_VALID)
    marks.append(time.perf_counter())
    Engine(SimDriver(design="sota"), program, supervisor, None, ENGINE_STEP_S).warm_up()
    marks.append(time.perf_counter())
    gc.collect()
    marks.append(time.perf_counter())
    names = ("supervisor", "first safety check", "step kernel", "gc.collect")
    print(", ".join(f"{name} {1e3 * (b - a):.1f} ms" for name, a, b in zip(names, marks, marks[1:])))


if __name__ == "__main__":
    main()
