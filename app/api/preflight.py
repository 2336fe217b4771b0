"""Pre-flight: a protocol simulated unpaced on the simulated rig, and what it predicts for the real run.

`evaluate` runs `closed_loop.run_protocol` (patient, controller, simulated rig with realism) and
reports per segment the analysis-window metrics and every actuator's saturated fraction, each
saturation episode, each excursion of a measured signal beyond a band of the safety supervisor
(`SafetyLimits`: reservoir pressures, levels — the warn band is the 25-45 mm of (2.59) — and pump
flow), min/max-envelope waveforms in clinical units, and a verdict:

- fail when a signal is not finite or crosses a trip band (the supervisor would fault the run);
- pass otherwise; warn-band excursions and saturations are listed with the reasons.

`PreflightWorker` runs evaluations in one worker process. The numba kernels hold the GIL for a whole
chunk (measured: 0.33 s with the 60 s protocol), so a worker *thread* would stall the server's event
loop; a process keeps it free. The process starts with the server and keeps its compiled kernels.
"""

import asyncio
import math
import multiprocessing
import os
import time
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool

import numpy as np

from app.engine.execution.closed_loop import run_protocol, segment_metrics_schema
from app.engine.limits import PREFLIGHT_DURATION_S
from app.engine.execution.metrics import ACTUATOR_NAMES
from app.engine.protocols.protocol import Protocol
from app.engine.execution.safety import SafetyLimits
from app.engine.execution.telemetry import decimate
from app.runtime.orphan import exit_with_parent
from app.store.clinical import clinical_column

MAX_EPISODES = 200
"""Saturation episodes listed at most (all are counted)."""

SATURATION_FLAGS = ("sat_lv", "sat_ao", "sat_back")
"""Record columns of the three actuators' saturation flags, in ACTUATOR_NAMES order."""

WAVEFORM_SIGNALS = (
    ("t_s", "s"), ("w_lv_Pa", "Pa"), ("y_ref_lv_Pa", "Pa"), ("y_lv_Pa", "Pa"), ("w_ao_Pa", "Pa"),
    ("y_ref_ao_Pa", "Pa"), ("y_ao_Pa", "Pa"), ("h_lv_m", "m"), ("h_ao_m", "m"), ("q_pump_m3_s", "m3/s"),
    ("q_back_m3_s", "m3/s"), ("x_hv_steps", "steps"), ("x_pv_lv", "1"), ("x_pv_ao", "1"), ("u_gp_V", "V"),
)
"""(record column, SI unit) of the predicted waveforms (closed_loop.RECORD_NAMES; shown in clinical units)."""


def _bands(limits: SafetyLimits) -> list[tuple[str, str, tuple, tuple]]:
    """(record column, SI unit, warn band, trip band in clinical units) of every checked measured signal."""
    return [
        ("y_lv_Pa", "Pa", limits.pressure_warn_mmHg, limits.pressure_trip_mmHg),
        ("y_ao_Pa", "Pa", limits.pressure_warn_mmHg, limits.pressure_trip_mmHg),
        ("h_lv_m", "m", limits.level_warn_mm, limits.level_trip_mm),
        ("h_ao_m", "m", limits.level_warn_mm, limits.level_trip_mm),
        ("q_pump_m3_s", "m3/s", limits.pump_flow_warn_L_min, limits.pump_flow_trip_L_min),
    ]


def check_duration(protocol: Protocol) -> str | None:
    """Why the protocol is too long for a pre-flight, or None."""
    if 0.0 < protocol.duration_s and PREFLIGHT_DURATION_S.contains(protocol.duration_s):
        return None
    return (f"{protocol.duration_s:g} s is outside the allowed range for a pre-flight "
            f"{PREFLIGHT_DURATION_S.low:g} (exclusive)-{PREFLIGHT_DURATION_S.high:g} s")


def _finite(value):
    """value with every non-finite float replaced by None (JSON has no NaN)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(v) for v in value]
    return value


def _episodes(flag: np.ndarray) -> list[tuple[int, int]]:
    """(first, last + 1) step index of every run of nonzero flags."""
    on = np.concatenate(([0], (flag != 0).astype(np.int8), [0]))
    edges = np.flatnonzero(np.diff(on))
    return list(zip(edges[0::2].tolist(), edges[1::2].tolist()))


def _segment_slices(protocol: Protocol, t: np.ndarray) -> list[tuple[str, float, float, slice]]:
    """(name, start, end, step slice) of each segment in protocol time."""
    out, start = [], 0.0
    for segment in protocol.segments:
        end = start + segment.duration_s
        lo, hi = np.searchsorted(t, [start - 1e-9, end - 1e-9])
        out.append((segment.name, start, end, slice(int(lo), int(hi))))
        start = end
    return out


def evaluate(protocol: Protocol, *, revision: int | None, sha256: str, design: str | None = None,
             controller: str | None = None, seed: int | None = None, points: int = 2000,
             limits: SafetyLimits = SafetyLimits()) -> dict:
    """Simulate a validated protocol and return the pre-flight report (models.PreflightReport as a dict)."""
    started = time.perf_counter()
    result = run_protocol(protocol, design, controller, seed)
    record = result.record
    t = record["t_s"]
    segments = _segment_slices(protocol, t)
    window_metrics = {s.name: segment_metrics_schema(s.metrics) for s in result.segments}
    actuators = ACTUATOR_NAMES[result.design]
    reasons, warnings, episodes, n_episodes, fail = [], [], [], 0, False

    segment_reports = []
    for name, start, end, steps in segments:
        fractions = {actuator: float(np.mean(record[flag][steps] != 0)) if steps.stop > steps.start else 0.0
                     for actuator, flag in zip(actuators, SATURATION_FLAGS)}
        segment_reports.append({"name": name, "start_s": start, "end_s": end, "metrics": window_metrics.get(name),
                                "saturated_fraction": fractions})
        for actuator, flag in zip(actuators, SATURATION_FLAGS):
            for lo, hi in _episodes(record[flag][steps]):
                n_episodes += 1
                if len(episodes) < MAX_EPISODES:
                    episodes.append({"actuator": actuator, "segment": name, "start_s": float(t[steps.start + lo]),
                                     "end_s": float(t[steps.start + hi - 1])})
        for column, si_unit, warn, trip in _bands(limits):
            clinical = clinical_column(column, si_unit)
            values, unit = clinical.values(record[column][steps]), clinical.unit
            if not np.all(np.isfinite(values)):
                fail = True
                reasons.append(f"{clinical.name} is not finite in segment '{name}'")
                continue
            for level, (low, high) in (("trip", trip), ("warn", warn)):
                outside = (values < low) | (values > high)
                if not outside.any():
                    continue
                warnings.append({"signal": clinical.name, "segment": name, "level": level, "unit": unit,
                                 "band_low": low, "band_high": high, "min": float(values.min()),
                                 "max": float(values.max()), "first_s": float(t[steps][np.argmax(outside)]),
                                 "fraction": float(outside.mean())})
                if level == "trip":
                    fail = True
                    reasons.append(f"{clinical.name} leaves the trip band {low:g}-{high:g} {unit} in segment '{name}' "
                                   f"(range {values.min():.1f}-{values.max():.1f} {unit}): the run would fault")
                break
    if not fail:
        reasons.append("no predicted signal reaches a trip limit of the safety supervisor")
    n_warn = sum(w["level"] == "warn" for w in warnings)
    if n_warn:
        reasons.append(f"{n_warn} warning-band excursion(s): see warnings")
    if n_episodes:
        reasons.append(f"{n_episodes} actuator saturation episode(s): see saturations")

    shown = decimate(np.column_stack([record[name] for name, _ in WAVEFORM_SIGNALS]), points)
    columns, units = {}, {}
    for i, (name, si_unit) in enumerate(WAVEFORM_SIGNALS):
        column = clinical_column(name, si_unit)
        columns[column.name] = column.values(shown[:, i]).tolist()
        units[column.name] = column.unit
    report = {
        "verdict": "fail" if fail else "pass", "reasons": reasons, "protocol": protocol.name, "revision": revision,
        "sha256": sha256, "design": result.design, "controller": result.controller,
        "seed": protocol.realism.seed if seed is None else seed, "duration_s": protocol.duration_s,
        "segments": segment_reports, "saturations": episodes, "saturation_episodes": n_episodes,
        "warnings": warnings, "waveforms": {"points": int(shown.shape[0]), "units": units, "columns": columns},
    }
    report["compute_s"] = time.perf_counter() - started
    return _finite(report)


class WorkerDied(RuntimeError):
    """The worker process ended (killed, out of memory); the next evaluation starts a new one."""


def _warm() -> None:
    """Import the engine in the worker so that the first pre-flight does not pay for it."""


class PreflightWorker:
    """One worker process for `evaluate`; requests queue for it."""

    def __init__(self) -> None:
        self._executor: ProcessPoolExecutor | None = None

    def _pool(self) -> ProcessPoolExecutor:
        if self._executor is None:
            self._executor = ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn"),
                                                 initializer=exit_with_parent, initargs=(os.getpid(),))
        return self._executor

    def start(self) -> None:
        """Start the worker process now (it imports the engine while the server starts)."""
        self._pool().submit(_warm)

    async def evaluate(self, protocol: Protocol, **options) -> dict:
        """`evaluate(protocol, **options)` in the worker (the protocol travels pickled); WorkerDied if the process ended, RuntimeError with the
        message of anything evaluate raised."""
        loop = asyncio.get_running_loop()
        try:
            return await loop.run_in_executor(self._pool(), _evaluate_in_worker, protocol, options)
        except BrokenProcessPool:
            self._executor = None
            raise WorkerDied("the pre-flight worker process died; it restarts with the next request") from None

    def close(self) -> None:
        """Stop the worker process now, even in the middle of an evaluation (its request then fails)."""
        executor, self._executor = self._executor, None
        if executor is None:
            return
        terminate = getattr(executor, "terminate_workers", None)  # Python 3.14+
        if terminate is not None:
            terminate()
            return
        processes = list(executor._processes.values())  # 3.11-3.13 have no public way to stop a busy worker
        executor.shutdown(wait=False, cancel_futures=True)
        for process in processes:
            process.terminate()
        for process in processes:
            process.join(5)


def _evaluate_in_worker(protocol: Protocol, options: dict) -> dict:
    """evaluate() in the worker process; any failure comes back as a RuntimeError with its message."""
    try:
        return evaluate(protocol, **options)
    except Exception as error:  # custom exception types need not survive pickling back to the server
        raise RuntimeError(f"{type(error).__name__}: {error}") from None
