"""The simulated rig as a driver: `SimulatedRig` (app/engine/plant/simulated.py) behind the Driver interface.

Nothing to connect; `read()` and `write()` are one compiled call each on the plant's own buffers. An unpaced
engine run hands the plant itself (`simulated_rig`) to the compiled chunk of steps (execution/loop.py), so the
two paths run the same kernels on the same state.
"""

import numpy as np

from app.drivers.base import Driver
from app.engine.plant.simulated import FaultSpec, SimulatedRig, parse_fault  # noqa: F401 (the sim driver's API)


class SimDriver(Driver):
    """The simulated rig (SimulatedRig's arguments). Starts at rest; `plant` may be set before the first read."""

    def __init__(self, *args, **options) -> None:
        self.simulated_rig = SimulatedRig(*args, **options)
        self.name = "sim"

    @property
    def plant(self) -> np.ndarray:
        """The plant state (rig.I_*), the simulated rig's own array."""
        return self.simulated_rig.plant

    @property
    def plant_params(self):
        """The mismatched RigParams the plant runs with."""
        return self.simulated_rig.plant_params

    @property
    def k(self) -> int:
        """Steps the plant has advanced (its time is k dt)."""
        return self.simulated_rig.k

    @property
    def applied(self) -> np.ndarray:
        """The actuator frame the plant runs with."""
        return self.simulated_rig.applied

    def open(self) -> None:
        """Nothing to connect: the rig is in process."""

    def read(self) -> tuple[np.ndarray, int]:
        """The sensor frame of this step (SimulatedRig.read)."""
        return self.simulated_rig.read()

    def write(self, actuators: np.ndarray) -> None:
        """Advance the plant one dt with this actuator frame."""
        self.simulated_rig.write(actuators)

    def safe_state(self) -> None:
        """Advance one dt in the safe state of the last command."""
        self.simulated_rig.safe_state()

    def close(self) -> None:
        """Leave the plant in its safe state."""
        self.safe_state()

    def stats(self) -> dict:
        """reads, writes, refused frames, safe-state calls, simulated time t_s, physical edges reached."""
        return self.simulated_rig.stats()
