"""`hmcl serve` and `hmcl token`: argument checks, first-start admin token, tokens that work on the server."""

import os
import re
import signal
import socket
import subprocess
import sys
import time

import httpx
import pytest

from api_support import PROTOCOLS_DIR
from app.cli import main


@pytest.mark.parametrize("argv,message", [
    (["serve", "--port", "70000"], "port 70000 is outside the allowed range 1-65535"),
    (["serve", "--port", "0"], "port 0 is outside the allowed range 1-65535"),
    (["serve", "--driver", "tcp://127.0.0.1:5"], "driver 'tcp://127.0.0.1:5' is unknown (allowed: sim, udp://HOST:PORT)"),
    (["serve", "--driver", "udp://rig.local:5005"], "host 'rig.local' is not an IP address literal"),
    (["serve", "--protocols-dir", "/no/such/dir"], "protocols directory '/no/such/dir' does not exist"),
    (["token", "create", "--role", "root"], "role 'root' is unknown (allowed: viewer, operator, admin)"),
])
def test_bad_arguments_are_one_line_and_exit_2(tmp_path, capsys, argv, message):
    assert main([*argv, "--data-dir", str(tmp_path / "data")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("hmcl: error: ") and message in err and err.count("\n") == 1
    assert not (tmp_path / "data").exists()  # nothing written


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def test_serve_prints_a_first_admin_token_once_and_cli_tokens_work(tmp_path, capsys):
    data = tmp_path / "data"
    assert main(["token", "create", "--role", "viewer", "--data-dir", str(data)]) == 0
    viewer = capsys.readouterr().out.strip()
    assert re.fullmatch(r"hmcl_[A-Za-z0-9_-]{43}", viewer)
    port = _free_port()
    command = [sys.executable, "-m", "app", "serve", "--port", str(port), "--data-dir", str(data),
               "--protocols-dir", str(PROTOCOLS_DIR), "--log-level", "info"]
    env = {k: v for k, v in os.environ.items() if k != "HMCL_ADMIN_TOKEN"}
    server = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
    try:
        first_line = server.stdout.readline()
        admin = re.search(r"admin token \(shown once, store it now\): (hmcl_\S+)", first_line).group(1)
        with httpx.Client(base_url=f"http://127.0.0.1:{port}/api/v1", timeout=5) as http:
            deadline = time.monotonic() + 30
            while True:
                try:
                    http.get("/health")
                    break
                except httpx.ConnectError:
                    assert time.monotonic() < deadline and server.poll() is None
                    time.sleep(0.1)
            assert http.get("/auth/whoami", headers={"Authorization": f"Bearer {admin}"}).json()["role"] == "admin"
            assert http.get("/auth/whoami", headers={"Authorization": f"Bearer {viewer}"}).json()["role"] == "viewer"
            assert len(http.get("/protocols", headers={"Authorization": f"Bearer {viewer}"}).json()) == len(
                list(PROTOCOLS_DIR.glob("*.yaml")))
            assert http.get(f"/health?probe=1&token={viewer}").status_code == 200  # as the live view passes it
    finally:
        server.terminate()
        output = server.communicate(timeout=20)[0]
    assert admin not in output  # printed once, on the first line only
    assert viewer not in output and "/api/v1/health?probe=1&token=*** " in output  # the access log redacts it
    assert server.returncode in (0, -signal.SIGTERM)  # uvicorn re-raises the signal after a graceful shutdown
