"""Real-time scheduling kept to the real-time part. The real-time CPU kept for the engine: `hmcl serve` keeps off it (every thread, and what it starts later), its
engine processes take it back (issue 15: a normal-priority thread inside a system call on the engine's CPU holds
off the SCHED_FIFO engine on a kernel that does not preempt kernel code)."""

import gc
import json
import os
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from app.runtime.engine_process import (
    REALTIME_CPU_ENV, REALTIME_PRIORITY, keep_off_realtime_cpu, leave_realtime_priority, realtime_cpu,
    request_realtime_priority,
)

CHILD = r"""
import json, multiprocessing, os, threading
from app.runtime.engine_process import REALTIME_CPU_ENV, keep_off_realtime_cpu, realtime_cpu, regain_realtime_cpu


def engine_like(out):
    out.put(sorted(os.sched_getaffinity(0)))
    regain_realtime_cpu()
    out.put(sorted(os.sched_getaffinity(0)))


def main():
    before = threading.Thread(target=threading.Event().wait, daemon=True)  # a thread that exists before
    before.start()
    reserved = realtime_cpu()
    said = keep_off_realtime_cpu(hardware_link=True)
    seen = {}
    after = threading.Thread(target=lambda: seen.update(cpus=sorted(os.sched_getaffinity(0))))
    after.start()
    after.join()
    context = multiprocessing.get_context("spawn")  # as the run manager starts an engine process
    out = context.Queue()
    engine = context.Process(target=engine_like, args=(out,))
    engine.start()
    spawned = [out.get(timeout=60), out.get(timeout=60)]
    engine.join(60)
    tasks = {int(t): sorted(os.sched_getaffinity(int(t))) for t in os.listdir("/proc/self/task")}
    print(json.dumps({"reserved": reserved, "said": said, "env": os.environ.get(REALTIME_CPU_ENV),
                      "tasks": sorted(tasks.values()), "later_thread": seen["cpus"], "realtime_cpu": realtime_cpu(),
                      "engine_spawned_on": spawned[0], "engine_after_regain": spawned[1]}))


if __name__ == "__main__":
    main()
"""


def _child(tmp_path, **env) -> dict:
    """CHILD run as a script (a spawned process needs its target in a file); what it printed."""
    (script := tmp_path / "child.py").write_text(CHILD)
    clean = {k: v for k, v in os.environ.items() if k != REALTIME_CPU_ENV}
    done = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=120,
                          env={**clean, **env}, cwd=Path(__file__).resolve().parent.parent)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout.strip().splitlines()[-1])


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="needs two CPUs to keep one")
def test_the_server_keeps_every_thread_off_the_realtime_cpu_and_names_it_for_its_engines(tmp_path):
    seen = _child(tmp_path)
    cpu, others = seen["reserved"], sorted(os.sched_getaffinity(0) - {seen["reserved"]})
    assert cpu == max(os.sched_getaffinity(0))
    assert seen["env"] == str(cpu) and seen["realtime_cpu"] == cpu  # its engine processes pin to the same CPU
    assert seen["tasks"] == [others] * len(seen["tasks"])  # the thread started before too
    assert seen["later_thread"] == others
    assert seen["engine_spawned_on"] == others and seen["engine_after_regain"] == sorted(os.sched_getaffinity(0))
    assert seen["said"] == f"CPU {cpu} kept for the engine; the server on CPU {', '.join(map(str, others))}"


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="needs two CPUs to keep one")
def test_an_operator_names_the_realtime_cpu_and_a_wrong_name_is_refused(tmp_path, monkeypatch):
    seen = _child(tmp_path, **{REALTIME_CPU_ENV: str(min(os.sched_getaffinity(0)))})
    assert seen["reserved"] == min(os.sched_getaffinity(0))
    assert min(os.sched_getaffinity(0)) not in seen["later_thread"]
    for wrong in ("one", "-1", str(os.cpu_count())):
        monkeypatch.setenv(REALTIME_CPU_ENV, wrong)
        with pytest.raises(ValueError, match=f"{REALTIME_CPU_ENV}='{wrong}' is not a CPU of this machine"):
            realtime_cpu()


def test_a_server_on_the_simulated_rig_only_keeps_every_cpu(monkeypatch):
    """No hardware link, no CPU named: nothing is pinned, so the API and the studies keep both cores."""
    monkeypatch.delenv(REALTIME_CPU_ENV, raising=False)
    before = os.sched_getaffinity(0)
    assert keep_off_realtime_cpu(hardware_link=False) == "simulated rig only: the server and its studies use every CPU"
    assert os.sched_getaffinity(0) == before and REALTIME_CPU_ENV not in os.environ


def test_hmcl_serve_refuses_a_wrong_realtime_cpu_with_exit_2(tmp_path):
    done = subprocess.run([sys.executable, "-m", "app", "serve", "--data-dir", str(tmp_path / "data"), "--port",
                           "1"], capture_output=True, text=True, timeout=120,
                          env={**os.environ, REALTIME_CPU_ENV: "cpu1"})
    assert done.returncode == 2
    assert f"{REALTIME_CPU_ENV}='cpu1' is not a CPU of this machine" in done.stderr
    assert not (tmp_path / "data").exists()  # nothing changed


def test_the_emulator_collects_before_it_asks_for_realtime_and_leaves_it_before_its_teardown(monkeypatch):
    """Its full collection (~60 ms) and its exit (~20 ms) at SCHED_FIFO 51 on the engine's CPU held off a paced
    engine there (issue 15): the set-up ends collected and frozen before the priority is asked for, and the
    priority is left before the summary and the exit."""
    import app.cli.emulator as cli
    from app.cli import build_parser
    from app.drivers.emulator import Emulator

    calls = []

    def request(*args, **options):
        calls.append(("request", gc.get_freeze_count()))
        return "normal (test)"

    monkeypatch.setattr(cli, "request_realtime_priority", request)
    monkeypatch.setattr(cli, "leave_realtime_priority", lambda: calls.append(("leave", None)))
    monkeypatch.setattr(Emulator, "run", lambda self, duration=None: calls.append(("run", None)) or {"steps": 0})
    gc.unfreeze()
    try:
        args = build_parser().parse_args(["emulator", "--port", "0", "--insecure-loopback", "--duration", "1"])
        assert args.func(args) == 0
        assert [name for name, _ in calls] == ["request", "run", "leave"]
        assert calls[0][1] > 0  # everything built so far was frozen before the request
    finally:
        gc.unfreeze()


def test_leaving_realtime_priority_restores_normal_scheduling():
    seen = {}

    def probe():
        seen["asked"] = request_realtime_priority(REALTIME_PRIORITY)
        leave_realtime_priority()
        seen["policy"] = os.sched_getscheduler(0)

    thread = threading.Thread(target=probe)
    thread.start()
    thread.join()
    assert seen["policy"] == os.SCHED_OTHER
