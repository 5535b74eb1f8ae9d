"""Run the app with uvicorn in a thread on a free localhost port (browser tests, screenshots)."""

from __future__ import annotations

import contextlib
import os
import shutil
import socket
import threading
import time

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def live_server(app):
    """Yield the base URL of ``app`` served on 127.0.0.1; stop the server afterwards."""
    import uvicorn

    port = free_port()
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 20
    while not server.started:
        if time.monotonic() > deadline or not thread.is_alive():
            raise RuntimeError("the app server did not start")
        time.sleep(0.02)
    try:
        yield f"http://127.0.0.1:{port}"
    finally:
        server.should_exit = True
        thread.join(timeout=10)


def browser_available() -> str | None:
    """None when the browser tests can run, else why not."""
    if not (os.path.exists(CHROMIUM) or shutil.which("chromium")):
        return f"{CHROMIUM} not installed"
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        return "playwright is not installed"
    return None


@contextlib.contextmanager
def app_process(data_root, *args: str, timeout_s: float = 120, src=None):
    """Yield the base URL of ``klane app --data-root DATA_ROOT ARGS`` run in its own process, as a user runs it
    (the server does not share the interpreter with the caller); stop it afterwards. The klane of ``src`` (a
    checkout's src/ folder; by default this checkout's) comes first on PYTHONPATH."""
    import subprocess
    import sys
    import tempfile
    import urllib.request
    from pathlib import Path

    port = free_port()
    src = str(src or Path(__file__).resolve().parents[2] / "src")
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([src, os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep))
    cmd = [sys.executable, "-m", "klane", "app", "--data-root", str(data_root), "--port", str(port), *args]
    log = tempfile.TemporaryFile(mode="w+")  # noqa: SIM115 (closed below) a file, not a pipe: a full pipe stalls the server
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=log, text=True)
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + timeout_s
    try:
        while True:
            if proc.poll() is not None:
                log.seek(0)
                raise RuntimeError(f"klane app exited with {proc.returncode}: {log.read()[-2000:]}")
            try:
                with urllib.request.urlopen(url + "/api/info", timeout=2):
                    break
            except OSError:
                if time.monotonic() > deadline:
                    raise RuntimeError(f"klane app did not answer on {url} within {timeout_s:.0f} s") from None
                time.sleep(0.1)
        yield url
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        log.close()
