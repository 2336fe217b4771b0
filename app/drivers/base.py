"""The driver interface (ros2_control's hardware interface: state = sensor frame, command = actuator frame).

A driver is opened once, then the engine calls, every 0.5 ms period, `read()` (the newest sensor frame
of this period, or None when nothing arrived: the safety supervisor's watchdog counts those) and
`write(actuators)` (the supervisor's actuator frame); neither blocks. `safe_state()` drives the rig to
its safe state at once; `close()` does that too and releases the hardware. Frames are float64 arrays
laid out by `app.engine.frames` (S_*, A_*), SI units; validity is a bit field (bit i: sensor i valid).

`open_driver("sim" | "udp://HOST:PORT", **options)` builds one from the `--driver` option.
"""

import ipaddress
from abc import ABC, abstractmethod

import numpy as np

UDP_SCHEME = "udp://"


class Driver(ABC):
    """A rig the engine reads sensor frames from and writes actuator frames to."""

    name: str
    """Short name of the driver and its target, e.g. 'sim' or 'udp://127.0.0.1:5005'."""
    clocked: bool = False
    """True when the target's sensor frames are the clock the paced engine follows (a real-time I/O target
    sampling at its own 2 kHz); False when the engine's own clock paces the rig (the simulated rig)."""

    @abstractmethod
    def open(self) -> None:
        """Connect to the rig; afterwards read() and write() may be called every period."""

    @abstractmethod
    def read(self) -> tuple[np.ndarray | None, int]:
        """(sensor frame, validity bits) of this period, or (None, 0) when no frame arrived.

        Returns within a few µs. The array is the driver's own buffer: valid until the next read()."""

    def wait(self, timeout_s: float) -> bool:
        """Block until a sensor frame can be read, at most timeout_s; True if one can. For an engine that paces
        itself on a target's frames instead of its own clock; a simulated rig always has its frame ready."""
        return True

    @abstractmethod
    def write(self, actuators: np.ndarray) -> None:
        """Send this period's actuator frame (A_*; A_SAFE set: the safe state); never blocks."""

    @abstractmethod
    def safe_state(self) -> None:
        """Drive the rig to its safe state now: safety valves closed, both pneumatic valves neutral, gear pump
        at 0 V; the pinch valve and the blood-pump speed hold their last command (frames.make_safe)."""

    @abstractmethod
    def close(self) -> None:
        """Put the rig in its safe state and release it."""

    @abstractmethod
    def stats(self) -> dict:
        """Counters of the driver (frames, faults, link statistics) by name, JSON-serialisable."""

    def __enter__(self):
        self.open()
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def check_ipv4(host: str) -> str:
    """host if it is an IPv4 address literal; ValueError otherwise (no name lookups: the link is configured)."""
    try:
        address = ipaddress.ip_address(host)
    except ValueError:
        raise ValueError(f"host '{host}' is not an IP address literal (e.g. 127.0.0.1)") from None
    if address.version != 4:
        raise ValueError(f"host '{host}' is not an IPv4 address (the UDP protocol runs over IPv4)")
    return host


def parse_address(text: str) -> tuple[str, int]:
    """(host, port) of 'HOST:PORT' with HOST an IPv4 literal and PORT 1-65535; ValueError otherwise."""
    host, sep, port_text = text.rpartition(":")
    if not sep or not host:
        raise ValueError(f"address '{text}' is not HOST:PORT")
    check_ipv4(host)
    if not port_text.isdigit() or not 1 <= int(port_text) <= 65535:
        raise ValueError(f"port '{port_text}' is outside the allowed range 1-65535")
    return host, int(port_text)


def check_driver_spec(spec: str) -> str:
    """spec if it names a driver ('sim' or 'udp://HOST:PORT' with an IPv4 HOST); ValueError with the reason otherwise."""
    if spec == "sim":
        return spec
    if spec.startswith(UDP_SCHEME):
        parse_address(spec[len(UDP_SCHEME):])
        return spec
    raise ValueError(f"driver '{spec}' is unknown (allowed: sim, udp://HOST:PORT)")


def open_driver(spec: str, **options) -> Driver:
    """The (not yet opened) driver named by spec: 'sim' (options: sim.SimDriver's) or 'udp://HOST:PORT'
    (options: udp.UdpDriver's). ValueError with the reason for any other spec."""
    if spec == "sim":
        from app.drivers.sim import SimDriver

        return SimDriver(**options)
    if spec.startswith(UDP_SCHEME):
        from app.drivers.udp import UdpDriver

        host, port = parse_address(spec[len(UDP_SCHEME):])
        return UdpDriver(host, port, **options)
    check_driver_spec(spec)
