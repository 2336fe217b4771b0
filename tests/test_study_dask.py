"""A study on a Dask distributed cluster (issue 17): a LocalCluster of two worker processes on loopback gives the
rows of the local run bit for bit (through run_study and through the HTTP API's allowed schedulers), a worker killed
mid-study has its chunks redone, and a scheduler that does not answer is one clear error within the timeout with
nothing written."""

import json
import os
import signal
import socket
import textwrap

import pyarrow.parquet as pq
import pytest

from app.cli import main
from app.studies import runner, schedulers
from app.studies.runner import run_study
from app.studies.study import load_study
from test_studies import study_file

distributed = pytest.importorskip("distributed")

STUDY = """
name: cluster
kind: patient
condition: hf-partial
duration_s: 8
design: {kind: random, members: 48, seed: 2}
parameters:
  pump_speed_rpm: {low: 4000, high: 6000}
  contractility: {low: 0.8, high: 1.2}
"""


@pytest.fixture(scope="module")
def cluster():
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None) as local:
        yield local



def test_a_cluster_gives_the_rows_of_the_local_run_bit_for_bit(tmp_path, cluster):
    study, _ = load_study(study_file(tmp_path, STUDY))
    remote = run_study(study, None, tmp_path / "dask", workers=2, scheduler=cluster.scheduler_address)
    local = run_study(study, None, tmp_path / "local", workers=1)
    assert remote["completed"] == local["completed"] == 48 and remote["failed"] == 0
    assert remote["scheduler"] == cluster.scheduler_address and local["scheduler"] == "local"
    rows = pq.read_table(tmp_path / "dask" / "members.parquet")
    assert rows.equals(pq.read_table(tmp_path / "local" / "members.parquet"))
    assert rows.column("member").to_pylist() == list(range(48))  # written in member order, each once
    assert remote["outputs"] == local["outputs"]


def test_a_worker_killed_mid_study_has_its_chunks_redone(tmp_path, cluster):
    client = distributed.Client(cluster.scheduler_address, set_as_default=False)
    pids = client.run(os.getpid)
    client.close()
    victim = next(iter(pids.values()))
    seen = []

    def kill_after_the_first_chunk(progress):
        seen.append(progress)
        if len(seen) == 1:  # the other chunks are on the workers now: one of them dies with its chunks
            os.kill(victim, signal.SIGKILL)

    study, _ = load_study(study_file(tmp_path, STUDY))
    remote = run_study(study, None, tmp_path / "dask", workers=2, progress=kill_after_the_first_chunk,
                       scheduler=cluster.scheduler_address)
    run_study(study, None, tmp_path / "local", workers=1)
    assert remote["completed"] == 48 and seen[-1].done == 48
    assert pq.read_table(tmp_path / "dask" / "members.parquet").equals(
        pq.read_table(tmp_path / "local" / "members.parquet"))
    cluster.wait_for_workers(2, timeout=60)  # the nanny restarted the killed worker
    client = distributed.Client(cluster.scheduler_address, set_as_default=False)
    assert victim not in client.run(os.getpid).values()  # it was killed during the study
    client.close()


def test_a_scheduler_that_does_not_answer_is_one_error_and_nothing_is_written(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(schedulers, "SCHEDULER_TIMEOUT_S", 2.0)
    with socket.socket() as probe:  # a loopback port nobody listens on
        probe.bind(("127.0.0.1", 0))
        silent = f"tcp://127.0.0.1:{probe.getsockname()[1]}"
    path = study_file(tmp_path, STUDY)
    out = tmp_path / "out"
    assert main(["study", str(path), "--out", str(out), "--scheduler", silent]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"the Dask scheduler {silent} did not answer within 2 s" in err[0], err
    assert not out.exists()
    assert main(["study", str(path), "--out", str(out), "--scheduler", "127.0.0.1:8786"]) == 2
    assert "not an address of the form tcp://HOST:PORT" in capsys.readouterr().err and not out.exists()


def test_a_cancelled_cluster_study_keeps_the_rows_that_ended(tmp_path, cluster, monkeypatch):
    monkeypatch.setattr(runner, "CHUNK_MEMBERS", 4)  # 12 chunks: the study is cancelled while most are running

    def cancel_after_some(progress):
        if progress.done >= 10:
            raise KeyboardInterrupt  # as Ctrl-C (or the API's SIGINT) in the middle of the study

    study, _ = load_study(study_file(tmp_path, STUDY))
    summary = run_study(study, None, tmp_path / "dask", workers=2, progress=cancel_after_some,
                        scheduler=cluster.scheduler_address)
    rows = pq.read_table(tmp_path / "dask" / "members.parquet").to_pylist()
    assert summary["cancelled"] and 10 <= summary["completed"] < 48 and len(rows) == summary["completed"]
    members = [r["member"] for r in rows]
    assert len(set(members)) == len(members)  # each once
    assert json.loads((tmp_path / "dask" / "summary.json").read_text())["cancelled"]


def test_a_study_started_over_http_on_an_allowed_scheduler_gives_the_local_rows_and_others_are_refused(tmp_path,
                                                                                                         cluster):
    """POST /api/v1/studies?scheduler= (hmcl serve --allow-scheduler's list) against the LocalCluster: the study's
    own process sends the chunks there, and its Parquet rows are the local run's bit for bit; a scheduler not on the
    list is a 422 naming query.scheduler and the allowed one, with nothing started."""
    import io
    import time

    from fastapi.testclient import TestClient

    from api_support import PROTOCOLS_DIR, ROLES, bearer
    from app.api.app import create_app
    from app.api.context import AppContext

    text = textwrap.dedent(STUDY).lstrip()
    context = AppContext.open(tmp_path / "data", protocols_dir=PROTOCOLS_DIR,
                              allowed_schedulers=(cluster.scheduler_address,))
    tokens = {role: context.api.create_token(role, label=f"test {role}")[0] for role in ROLES}
    try:
        with TestClient(create_app(context)) as client:
            def post(scheduler):
                return client.post(f"/api/v1/studies?scheduler={scheduler}", content=text,
                                   headers={"Content-Type": "text/yaml", **bearer(tokens["operator"])})

            refused = post("tcp://127.0.0.1:1")
            assert refused.status_code == 422
            error = refused.json()["errors"][0]
            assert error["field"] == "query.scheduler" and f"(allowed: {cluster.scheduler_address};" in error["message"]
            assert client.get("/api/v1/studies", headers=bearer(tokens["viewer"])).json() == []  # nothing started
            started = post(cluster.scheduler_address)
            assert started.status_code == 202 and started.json()["scheduler"] == cluster.scheduler_address
            location = started.headers["Location"]
            deadline = time.monotonic() + 180
            while (study := client.get(location, headers=bearer(tokens["viewer"])).json())["state"] == "running":
                assert time.monotonic() < deadline, study
                time.sleep(0.2)
            assert study["state"] == "done" and study["summary"]["scheduler"] == cluster.scheduler_address
            assert study["summary"]["completed"] == 48 and study["summary"]["failed"] == 0
            remote = pq.read_table(io.BytesIO(client.get(f"{location}/members?format=parquet",
                                                         headers=bearer(tokens["viewer"])).content))
    finally:
        context.close()
    local_study, _ = load_study(study_file(tmp_path, STUDY))
    local = run_study(local_study, None, tmp_path / "local", workers=1)
    assert remote.equals(pq.read_table(tmp_path / "local" / "members.parquet"))
    assert study["summary"]["outputs"] == local["outputs"]
