"""The engine process's command inbox: the parent's queue polled by the loop, never waiting, and an abort once the
parent is gone."""

import multiprocessing
import os
import time

from app.engine.execution.loop import Command
from app.runtime.engine_process import CommandInbox


def _queue_with(*commands):
    queue = multiprocessing.get_context("spawn").Queue()
    for command in commands:
        queue.put(command)
    time.sleep(0.2)  # the feeder thread writes them into the pipe
    return queue


def test_the_inbox_returns_what_arrived_and_never_waits():
    queue = _queue_with(Command("stop", "api:alice"), Command("ack", "api:bob"))
    inbox = CommandInbox(queue, os.getppid())
    assert [c.kind for c in inbox()] == ["stop", "ack"]
    started = time.perf_counter()
    assert inbox() == []
    assert time.perf_counter() - started < 0.05  # an empty queue answers at once (no timeout)


def test_the_inbox_aborts_the_run_when_the_parent_process_is_gone():
    inbox = CommandInbox(_queue_with(), parent_pid=os.getppid() + 1)
    assert inbox() == [Command("abort", "engine: parent process gone")]


def test_the_inbox_aborts_the_run_when_the_parents_end_of_the_queue_broke():
    queue = _queue_with()
    queue.close()
    assert CommandInbox(queue, os.getppid())()[-1] == Command("abort", "engine: parent process gone")
