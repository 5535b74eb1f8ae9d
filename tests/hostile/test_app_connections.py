"""A pile of stalled uploads does not starve the app (issue 26, item 3): ``klane app`` run as a user runs it, with
its file descriptors limited to 256 (``ulimit -n 256``), holds 300 uploads that announced a body and stalled, and
still answers ``GET /api/info``: past its connection cap it drops the connection that has waited longest for its
request, not the new one."""

from __future__ import annotations

import os
import shlex
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest

from tests.app import conftest as app_fixtures
from tests.app.live import free_port

_tree_template, tree = app_fixtures._tree_template, app_fixtures.tree
SRC = Path(__file__).resolve().parents[2] / "src"
STALLED = 300
FD_LIMIT = 256


def _get_info(url: str, timeout: float) -> int:
    with urllib.request.urlopen(url + "/api/info", timeout=timeout) as res:
        return res.status


@pytest.mark.slow  # ~6 s: the app's start-up and 300 connections
def test_three_hundred_stalled_uploads_under_ulimit_256_leave_api_info_answerable(tree, tmp_path):
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(SRC), os.environ.get("PYTHONPATH", "")]))
    app = [sys.executable, "-m", "klane", "app", "--data-root", str(tree), "--port", str(port)]
    cmd = ["bash", "-c", f"ulimit -n {FD_LIMIT} && exec {shlex.join(app)}"]
    log = open(tmp_path / "app.log", "w+")  # noqa: SIM115 (closed below) a file: a full pipe would stall the app
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=log)
    socks: list[socket.socket] = []
    try:
        deadline = time.monotonic() + 120
        while True:
            assert proc.poll() is None, (tmp_path / "app.log").read_text()[-2000:]
            try:
                _get_info(url, 2)
                break
            except OSError:
                assert time.monotonic() < deadline, "klane app did not start"
                time.sleep(0.1)
        head = (
            b"PUT /api/sequences/seq_1/calib HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json\r\n"
            b'Content-Length: 100000\r\n\r\n{"values": {'
        )
        for _ in range(STALLED):  # each announces 100 kB, sends 12 bytes and stalls
            sock = socket.create_connection(("127.0.0.1", port), timeout=5)
            try:
                sock.sendall(head)
            except OSError:
                pass  # the app may already have dropped it: that is what it should do
            socks.append(sock)
        time.sleep(0.5)
        answered = []
        for _ in range(3):  # each while the 300 stall (their body deadline is 30 s away)
            try:
                answered.append(_get_info(url, 5))
            except OSError as exc:
                answered.append(repr(exc))
        assert answered == [200, 200, 200], answered
        assert proc.poll() is None, "the app died"
    finally:
        for sock in socks:
            sock.close()
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        log.close()
