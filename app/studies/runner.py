"""Running a study: its members on this machine's cores, a row each streamed to a Parquet table, and a summary.

A member of the patient kind gives the hemodynamics of `hmcl simulate` (the virtual patient with the HeartMate 3,
its last 10 beats); one of the closed-loop kind runs `fast.run_fast` (the engine's own compiled step on the
simulated rig, as `hmcl run --fast`) and gives its state, fault and every analysis window's metrics
(`<window>.<group>.<measure>`, the run schema). A member that cannot run (a protocol its parameters make invalid,
too few beats) gets its `error` and no outputs; the study goes on.

Members run in chunks (`run_chunk`, in their fixed order). The patient kind's chunks of CHUNK_MEMBERS go through
the many-patient kernel (`cohort.simulate_cohort`: the members of a chunk advance together on `workers` threads,
default every core), in this process. The closed-loop kind's members run one at a time (`run_member`) in a pool of
worker processes (spawn; `workers`) when the study is long enough to pay for starting one (POOL_WORTH_S), else in
this process. Results come back in order, and each batch of BATCH_ROWS rows is written as it completes, so memory
stays flat and a cancelled study (Ctrl-C) keeps every finished row. A member's result does not depend on the
process, thread or chunk that ran it: the rows are the same.
"""

import itertools
import json
import math
import multiprocessing
import os
import time
from pathlib import Path

import numba
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from app.engine.execution.fast import run_fast
from app.engine.execution.metrics import segment_schema
from app.engine.limits import PATIENT_INPUTS
from app.engine.physiology.cohort import CohortMember, simulate_cohort
from app.engine.physiology.heart_sim import simulate, summarize, summary_clinical
from app.engine.physiology.patient_params import load_patient_set
from app.engine.protocols.protocol import Protocol
from app.studies.study import Study, members
from app.units import ml_to_m3

BATCH_ROWS = 64
"""Rows written to the Parquet file at a time."""

CHUNK_MEMBERS = 64
"""Patient members run together by one call of the many-patient kernel: two blocks of cohort.BLOCK, one per core of
this machine. Progress and Ctrl-C act between chunks (a chunk of 64 members x 60 s takes ~3 s here), so a chunk is
no larger; a cancelled chunk's rows are not written."""

POOL_WORTH_S = 10.0
"""A pool of worker processes is started only when the members left would take at least this long one after another
(estimated from the first member, which runs here): each spawned worker imports numpy, scipy and numba and loads the
kernels first, about 4 s (measured with benchmarks/study_speed.py: 40 patient members of 20 s took 0.9 s serially
and 5.2 s on a fresh pool of 2)."""


def cohort_member(study: Study, member: dict) -> CohortMember:
    """A patient-kind member's inputs: its parameters, else its condition's defaults."""
    patient_set = load_patient_set(member.get("condition", study.condition))
    return CohortMember(patient_set, member.get("hr_bpm", patient_set.default_heart_rate_bpm),
                        member.get("pump_speed_rpm", patient_set.default_pump_speed_rpm),
                        contractility=member.get("contractility", 1.0),
                        systemic_resistance=member.get("systemic_resistance", 1.0),
                        blood_volume_change_m3=ml_to_m3(member.get("blood_volume_change_mL", 0.0)))


def _outputs(summary) -> dict:
    """A member's summary_clinical outputs, lists left out (a row holds numbers and words)."""
    return {k: v for k, v in summary_clinical(summary).items() if not isinstance(v, list)}


def patient_member(study: Study, member: dict) -> dict:
    """Hemodynamics of one patient-kind member through the single-patient kernel (`heart_sim.simulate`): the
    reference the many-patient kernel is tested against and the benchmark's serial baseline."""
    m = cohort_member(study, member)
    return _outputs(summarize(simulate(m.patient_set, m.hr_bpm, study.duration_s, m.speed_rpm,
                                       contractility=m.contractility, systemic_resistance=m.systemic_resistance,
                                       blood_volume_change_m3=m.blood_volume_change_m3)))


def member_protocol(protocol: Protocol, member: dict) -> Protocol:
    """The protocol with the member's patient inputs and condition on every patient segment and its realism profile,
    validated again (a member may make it invalid: ValueError naming why)."""
    data = protocol.model_dump()
    for segment in data["segments"]:
        if segment["condition"] is None:
            continue
        for name in ("hr_bpm", "pump_speed_rpm", *PATIENT_INPUTS):
            if name in member:
                segment[name] = member[name]
        if "condition" in member:
            segment["condition"] = {"base": member["condition"], "overrides": {}}
    if "realism" in member:
        data["realism"]["profile"] = member["realism"]
    return Protocol.model_validate(data)


def closed_loop_member(protocol: Protocol, member: dict) -> dict:
    """State, fault and analysis-window metrics of one closed-loop member (hmcl run --fast)."""
    result = run_fast(member_protocol(protocol, member), controller=member.get("controller"),
                      seed=int(member["seed"]) if "seed" in member else None, keep_rows=False)
    row = {"state": result.state, "fault_cause": result.fault_cause}
    for window in result.windows:
        for group, measures in segment_schema(window["metrics"]).items():
            for measure, value in (measures.items() if isinstance(measures, dict) else [("", measures)]):
                row[".".join(filter(None, (window["name"], group, measure)))] = value
    return row


def run_member(args) -> dict:
    """One member's row: its index, its parameters, then its outputs or its error."""
    index, study, protocol, member = args
    row = {"member": index, **member}
    try:
        row.update(patient_member(study, member) if study.kind == "patient" else closed_loop_member(protocol, member))
        row["error"] = None
    except ValueError as error:
        row["error"] = str(error).splitlines()[0]
    return row


def patient_rows(study: Study, members: list[tuple[int, dict]]) -> list[dict]:
    """The rows of patient-kind members (index, parameters) run together through `cohort.simulate_cohort`."""
    results = simulate_cohort([cohort_member(study, m) for _, m in members], study.duration_s)
    rows = []
    for (index, member), result in zip(members, results):
        failed = isinstance(result, ValueError)
        rows.append({"member": index, **member, **({} if failed else _outputs(result)),
                     "error": str(result).splitlines()[0] if failed else None})
    return rows


def run_chunk(study: Study, protocol: Protocol | None, members: list[tuple[int, dict]]) -> list[dict]:
    """The rows of one chunk of members (index, parameters), in order: the patient kind's together through the
    many-patient kernel, the closed-loop kind's one after another (`run_member`)."""
    if study.kind == "patient":
        return patient_rows(study, members)
    return [run_member((index, study, protocol, member)) for index, member in members]


TEXT_COLUMNS = ("error", "state", "fault_cause", "condition", "controller", "realism")
"""Columns of words: typed as text even when the first batch holds none of them (an error that comes later)."""


def _schema(rows: list[dict], names: list[str]) -> pa.Schema:
    """The first batch's column types; a column that is null throughout it is text (TEXT_COLUMNS) or a number."""
    inferred = pa.Table.from_pylist(rows).select(names).schema
    return pa.schema([pa.field(f.name, (pa.string() if f.name in TEXT_COLUMNS else pa.float64())
                               if pa.types.is_null(f.type) else f.type) for f in inferred])


class _ParquetRows:
    """Rows appended in batches to one Parquet file; the columns are the first batch's (later rows missing one get a
    null, a column a later row adds is listed in `dropped`)."""

    def __init__(self, path: Path) -> None:
        self.path, self._writer, self._names, self.dropped = path, None, None, set()

    def write(self, rows: list[dict]) -> None:
        if self._writer is None:
            self._names = list(dict.fromkeys(k for row in rows for k in row))
            self._writer = pq.ParquetWriter(self.path, _schema(rows, self._names))
        self.dropped.update(k for row in rows for k in row if k not in self._names)
        table = pa.Table.from_pylist([{k: row.get(k) for k in self._names} for row in rows],
                                     schema=self._writer.schema)
        self._writer.write_table(table)

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()


def _summary(study: Study, total: int, rows_numeric: dict, done: int, failed: int, seconds: float,
             cancelled: bool) -> dict:
    outputs = {name: {"min": float(np.nanmin(v)), "median": float(np.nanmedian(v)), "max": float(np.nanmax(v))}
               for name, v in ((n, np.asarray(vals, dtype=float)) for n, vals in rows_numeric.items())
               if np.isfinite(v).any()}
    """min / median / max of every numeric column over the members that have it (parameters included)."""
    return {"study": study.name, "kind": study.kind, "members": total, "completed": done, "failed": failed,
            "cancelled": cancelled, "seconds": seconds, "members_per_s": done / seconds if seconds > 0 else None,
            "outputs": outputs}


def run_study(study: Study, protocol: Protocol | None, out_dir: str | Path, workers: int | None = None,
              progress=None, pool_worth_s: float = POOL_WORTH_S) -> dict:
    """Run every member; write `members.parquet` and `summary.json` into out_dir; return the summary.

    progress(done, total) is called after each member. Ctrl-C cancels: the rows finished so far are kept and the
    summary says `cancelled`. workers: the patient kind's threads, the closed-loop kind's processes (default every
    core); pool_worth_s: the serial time from which the closed-loop kind starts a pool (module docstring)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    indexed = list(enumerate(members(study)))
    todo = [(i, study, protocol, m) for i, m in indexed]
    workers = max(1, min(workers or os.cpu_count() or 1, len(todo)))
    table, batch, numeric = _ParquetRows(out / "members.parquet"), [], {}
    done = failed = 0
    cancelled = False
    started = time.perf_counter()
    pool = None
    threads = numba.get_num_threads()
    try:
        if study.kind == "patient":
            numba.set_num_threads(min(workers, numba.config.NUMBA_NUM_THREADS))
            rows = itertools.chain.from_iterable(run_chunk(study, protocol, indexed[i:i + CHUNK_MEMBERS])
                                                 for i in range(0, len(indexed), CHUNK_MEMBERS))
        else:
            first = time.perf_counter()
            head = [run_member(todo[0])] if todo else []
            if workers > 1 and (time.perf_counter() - first) * (len(todo) - 1) >= pool_worth_s:
                pool = multiprocessing.get_context("spawn").Pool(workers)
                rest = pool.imap(run_member, todo[1:], chunksize=max(1, len(todo) // (8 * workers)))
            else:
                rest = map(run_member, todo[1:])
            rows = itertools.chain(head, rest)
        for row in rows:
            done += 1
            failed += row["error"] is not None
            for key, value in row.items():
                if isinstance(value, (int, float)) and not isinstance(value, bool) and key != "member":
                    numeric.setdefault(key, []).append(value if math.isfinite(value) else math.nan)
            batch.append(row)
            if len(batch) >= BATCH_ROWS:
                table.write(batch)
                batch = []
            if progress is not None:
                progress(done, len(todo))
    except KeyboardInterrupt:
        cancelled = True
    finally:
        numba.set_num_threads(threads)
        if pool is not None:
            pool.terminate()
        if batch:
            table.write(batch)
        table.close()
    summary = _summary(study, len(todo), numeric, done, failed, time.perf_counter() - started, cancelled)
    summary["columns_dropped"] = sorted(table.dropped)
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    return summary
