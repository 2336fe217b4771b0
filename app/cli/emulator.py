"""`hmcl emulator`: the simulated rig behind the UDP protocol as a separate process (app/drivers/emulator.py).

Prints one line when it listens (`hmcl emulator: <design> rig on udp://HOST:PORT ...`; with --port 0
the port the OS chose), runs until --duration, SIGTERM or Ctrl-C, then prints its counters as one
JSON object.
"""

import argparse
import json
import signal
import sys

from app.cli.errors import CliError, require_in_range
from app.drivers.base import check_ipv4, parse_address
from app.drivers.emulator import SENSOR_COPIES, Emulator, Impairments
from app.drivers.sim import SimDriver, parse_fault
from app.drivers.udp_frames import link_auth, load_key
from app.engine.control.controller import DESIGNS
from app.engine.limits import ENGINE_STEP_S, Range
from app.engine.plant.realism import REALISM_PROFILES
from app.runtime.engine_process import REALTIME_PRIORITY, leave_realtime_priority, request_realtime_priority

PORT = Range(0, 65535)
"""UDP port to listen on (0: the OS chooses one)."""
DELAY_MS = Range(0.0, 1000.0)
"""Added latency and jitter, ms: up to a second, far beyond anything the 1.5 ms watchdogs tolerate."""
LOSS = Range(0.0, 1.0)
"""Fraction of sensor frames dropped."""
COPIES = Range(1, 4)
"""Datagrams per sensor frame the emulator may send."""
DURATION_S = Range(ENGINE_STEP_S, 7 * 86400.0)
"""Run time, s: at least one step, at most a week."""
TARGET_PRIORITY = REALTIME_PRIORITY + 1
"""SCHED_FIFO priority of --realtime: above the engine's, on the engine's CPU, so the target's clock preempts an
engine step still running at its deadline, as separate hardware would not wait for it."""


def _number(name: str, text: str, kind=float):
    """text as a number, or a CliError naming it."""
    try:
        return kind(text)
    except ValueError:
        raise CliError(f"{name} '{text}' is not {'an integer' if kind is int else 'a number'}") from None


def _in_range(name: str, value, allowed: Range, unit: str = ""):
    """require_in_range, with the message's spacing right for a unitless value."""
    try:
        return require_in_range(name, value, allowed, unit)
    except CliError as error:
        raise CliError(" ".join(str(error).split())) from None


def _choice(name: str, value: str, allowed) -> str:
    if value not in allowed:
        raise CliError(f"{name} '{value}' is unknown (allowed: {', '.join(allowed)})")
    return value


REALTIME_REFUSED = ("real-time scheduling refused by the OS (needs CAP_SYS_NICE or root): the emulator runs at "
                    "normal priority, where a loaded machine can delay its frames past the engine's 1.5 ms watchdog "
                    "and fault runs (measured: 3 of 4 paced runs of partial-91 on the 2-core test machine)")


def run(args) -> int:
    """Validate every option, then serve the rig until the duration ends or a signal stops it."""
    port = _in_range("port", _number("port", args.port, int), PORT)
    try:
        host = check_ipv4(args.host)
        peer = parse_address(args.peer) if args.peer else None
        faults = [parse_fault(text) for text in args.fault]
        key = load_key(args.key_file) if args.key_file else None
        link_auth(key, args.insecure_loopback, host)
    except ValueError as error:
        raise CliError(str(error)) from None
    design = _choice("design", args.design, DESIGNS)
    realism = REALISM_PROFILES[_choice("realism", args.realism, REALISM_PROFILES)]
    latency_ms = _in_range("latency", _number("latency", args.latency_ms), DELAY_MS, "ms")
    jitter_ms = _in_range("jitter", _number("jitter", args.jitter_ms), DELAY_MS, "ms")
    loss = _in_range("loss", _number("loss", args.loss), LOSS)
    copies = _in_range("copies", _number("copies", args.copies, int), COPIES)
    seed = _number("seed", args.seed, int)
    if seed < 0:
        raise CliError(f"seed {seed} is outside the allowed range 0 or more")
    duration = None if args.duration is None else _in_range(
        "duration", _number("duration", args.duration), DURATION_S, "s")
    sim = SimDriver(design, seed, realism, faults)
    try:
        emulator = Emulator(host, port, sim, Impairments(latency_ms * 1e-3, jitter_ms * 1e-3, loss), seed, peer,
                            copies=copies, key=key, insecure_loopback=args.insecure_loopback)
    except OSError as error:
        raise CliError(f"cannot listen on udp://{host}:{port}: {error.strerror}") from None
    for signum in (signal.SIGTERM, signal.SIGINT):
        signal.signal(signum, lambda *_: emulator.stop())
    scheduling = request_realtime_priority(TARGET_PRIORITY, pin=True) if args.realtime else "normal"
    if args.realtime and not scheduling.startswith("SCHED_FIFO"):
        print(f"hmcl emulator: {REALTIME_REFUSED}", file=sys.stderr, flush=True)
    bound_host, bound_port = emulator.address
    print(f"hmcl emulator: {design} rig on udp://{bound_host}:{bound_port}, 2 kHz, latency {latency_ms:g} ms, "
          f"jitter {jitter_ms:g} ms, loss {loss:g}, {len(faults)} fault(s), scheduling {scheduling}", flush=True)
    try:
        summary = emulator.run(duration)
    finally:
        leave_realtime_priority()
        emulator.close()
    print(json.dumps(summary), flush=True)
    return 0


def register(subparsers) -> None:
    """Add `emulator` to the hmcl command parser."""
    parser = subparsers.add_parser(
        "emulator", help="serve the simulated rig over the UDP real-time protocol",
        description="Run the rig physics (the sim driver's plant and realism) behind the UDP protocol of "
                    "docs/udp-protocol.md, paced at 2 kHz, with network impairments and sensor faults. It "
                    "sends to the address its valid actuator frames come from (or --peer) and enters its safe "
                    "state when no actuator frame arrives for 3 periods.")
    parser.add_argument("--port", required=True, help="UDP port to listen on, 0-65535 (0: the OS chooses)")
    parser.add_argument("--host", default="127.0.0.1", help="IPv4 address to listen on (default 127.0.0.1)")
    parser.add_argument("--peer", default=None, help="engine address HOST:PORT to send to from the start "
                                                     "(with a key: the only address that may bind)")
    parser.add_argument("--key-file", default=None, help="pre-shared link key, hexadecimal (docs/udp-protocol.md §10); "
                                                         "the engine's driver gives the same: udp://HOST:PORT?key-file=PATH")
    parser.add_argument("--insecure-loopback", action="store_true",
                        help="no key: unauthenticated version-1 frames, allowed on a loopback address only")
    parser.add_argument("--design", default="sota", help="rig design: sota | atraumatic (default sota)")
    parser.add_argument("--realism", default="default", help=f"realism profile: {' | '.join(REALISM_PROFILES)} (default default)")
    parser.add_argument("--latency-ms", default="0", help="added latency of the sensor frames, 0-1000 ms")
    parser.add_argument("--jitter-ms", default="0", help="jitter: ± uniform around the latency, 0-1000 ms")
    parser.add_argument("--loss", default="0", help="fraction of sensor datagrams dropped, each copy on its own, 0-1")
    parser.add_argument("--copies", default=str(SENSOR_COPIES),
                        help=f"datagrams sent per sensor frame, 1-4 (default {SENSOR_COPIES}: redundant transmission)")
    parser.add_argument("--fault", action="append", default=[], metavar="SIGNAL:KIND@T_S[..UNTIL_S][:VALUE]",
                        help="sensor fault, repeatable: KIND nan | stuck | offset | dropout, times in s from "
                             "the start, VALUE in the signal's SI unit (offset: required), e.g. p_lv_Pa:nan@2")
    parser.add_argument("--seed", default="0", help="seed of plant mismatch, offsets, noise and impairments, 0 or more")
    parser.add_argument("--duration", default=None, help="run time, s (default: until SIGTERM or Ctrl-C)")
    parser.add_argument("--realtime", action=argparse.BooleanOptionalAction, default=True,
                        help=f"(default; --no-realtime to run at normal priority) ask for SCHED_FIFO scheduling at "
                             f"{TARGET_PRIORITY}, one above the paced engine's, on the "
                             "CPU an engine with a UDP driver pins itself to (the highest-numbered), so that a stall "
                             "of that CPU stops both at once instead of silencing the target for the engine's watchdog")
    parser.set_defaults(func=run)
