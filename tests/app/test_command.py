"""`klane app`: arguments, errors, binding to 127.0.0.1, and a real start in a subprocess."""

from __future__ import annotations

import contextlib
import os
import socket
import subprocess
import sys
import time

import httpx
import pytest

from klane.cli import main
from tests.app.live import free_port


@pytest.fixture
def served(monkeypatch):
    calls = []
    monkeypatch.setattr("klane.app.server.bind", lambda host, port: contextlib.nullcontext())
    monkeypatch.setattr("klane.app.server.serve", lambda app, host, port, sock=None: calls.append((app, host, port)))
    return calls


def test_busy_port_fails_before_printing_the_url(tree, monkeypatch, capsys):
    calls = []
    monkeypatch.setattr("klane.app.server.serve", lambda app, host, port, sock=None: calls.append(sock))
    with socket.socket() as other:  # another app already listening there
        other.bind(("127.0.0.1", 0))
        other.listen(1)
        port = other.getsockname()[1]
        assert main(["app", "--data-root", str(tree), "--port", str(port)]) == 2
    out, err = capsys.readouterr()
    assert "http://" not in out and calls == []
    assert err.startswith("klane app: --port") and "in use" in err and len(err.strip().splitlines()) == 1


@pytest.mark.slow  # ~1 s: serves the app on a socket
def test_the_bound_socket_is_served(tree, monkeypatch, capsys):
    calls = []
    monkeypatch.setattr("klane.app.server.serve", lambda app, host, port, sock=None: calls.append(sock.getsockname()))
    port = free_port()
    assert main(["app", "--data-root", str(tree), "--port", str(port)]) == 0
    assert calls == [("127.0.0.1", port)] and f"http://127.0.0.1:{port}/" in capsys.readouterr().out


def test_default_binds_localhost_and_prints_url(tree, served, capsys):
    assert main(["app", "--data-root", str(tree)]) == 0
    app, host, port = served[0]
    assert (host, port) == ("127.0.0.1", 8765)
    from klane.models.zoo import DEFAULT_PRELABELLER, zoo_model

    # the shipped pre-labeller is active when no --ckpt, --model or --pred-dir is named
    assert app.state.klane.models.active.path == zoo_model(DEFAULT_PRELABELLER).path
    assert "http://127.0.0.1:8765/" in capsys.readouterr().out


def test_other_host_warns(tree, served, capsys):
    assert main(["app", "--data-root", str(tree), "--host", "0.0.0.0", "--port", "9000"]) == 0
    assert served[0][1:] == ("0.0.0.0", 9000)
    assert "anyone who can reach" in capsys.readouterr().out


@pytest.mark.slow  # ~0.9 s
def test_heuristic_model(tree, served):
    pytest.importorskip("klane.heuristic")
    assert main(["app", "--data-root", str(tree), "--model", "heuristic"]) == 0
    assert served[0][0].state.klane.predictor.name == "heuristic"


@pytest.mark.parametrize(
    "args, words",
    [
        (["--data-root", "/nonexistent/klane"], "/nonexistent/klane"),
        (["--ckpt", "/nonexistent/model.pt"], "model.pt"),
        (["--port", "70000"], "--port"),
    ],
)
def test_bad_arguments(tree, served, capsys, args, words):
    argv = ["app", "--data-root", str(tree)] + args if args[0] != "--data-root" else ["app"] + args
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("klane app:") and words in err and len(err.strip().splitlines()) == 1
    assert served == []


def test_ckpt_and_model_exclusive(tree, served):
    with pytest.raises(SystemExit):
        main(["app", "--data-root", str(tree), "--ckpt", "a.pt", "--model", "heuristic"])


@pytest.mark.slow  # ~1.3 s
def test_real_server_in_a_subprocess(tree):
    port = free_port()
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([os.path.abspath("src"), os.environ.get("PYTHONPATH", "")]))
    proc = subprocess.Popen(
        [sys.executable, "-m", "klane", "app", "--data-root", str(tree), "--port", str(port)],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=env,
    )
    try:
        line = proc.stdout.readline()
        while line.startswith("INFO "):  # the default pre-labeller's load is logged before the address
            line = proc.stdout.readline()
        assert f"http://127.0.0.1:{port}/" in line
        deadline = time.monotonic() + 20
        while True:
            try:
                info = httpx.get(f"http://127.0.0.1:{port}/api/info", timeout=2).json()
                break
            except httpx.TransportError:
                if time.monotonic() > deadline or proc.poll() is not None:
                    raise
                time.sleep(0.1)
        assert info["frames"] == 5
        # a page whose DNS name was rebound to 127.0.0.1 sends its own Host header: refused
        evil = httpx.get(f"http://127.0.0.1:{port}/api/info", headers={"Host": f"evil.example:{port}"}, timeout=5)
        assert evil.status_code == 403
        assert httpx.get(f"http://localhost:{port}/api/info", timeout=5).status_code == 200
    finally:
        proc.terminate()
        proc.wait(timeout=10)
