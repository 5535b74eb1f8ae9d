"""The app under hostile and unlucky conditions: two
app processes saving on one tree, a full or read-only disk, stalled uploads, piles of connections, and the temp files
a killed app left. Each asserts the HTTP status, a one-line JSON detail naming the file, and that the tree is
byte-identical unless a save was accepted.
"""

from __future__ import annotations

import shutil
import socket
import subprocess
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager

import pytest

from tests.app import conftest as app_fixtures
from tests.app.tree import CALIB, TS
from tests.hostile.test_app import client_for, one_line

_tree_template, tree = app_fixtures._tree_template, app_fixtures.tree


def lanes(y: float) -> dict:
    return {"2": [[3.0, y], [40.0, y]]}


# ---- item 3: two apps on one tree ----------------------------------------------------------------------------------


@pytest.mark.slow
def test_two_apps_on_one_tree_never_both_accept_a_save_on_one_version(tree):
    """Two app instances (separate state, as two processes have) race 30 pairs of saves, each pair on the version
    both loaded: exactly one of each pair is accepted, the other gets 409."""
    apps = [client_for(tree), client_for(tree)]
    url = f"/api/frames/{TS['unlabelled']}/label"
    both = []
    with ThreadPoolExecutor(2) as pool:
        for round_ in range(30):
            version = apps[0].get(url).json()["version"]
            start = threading.Barrier(2)

            def save(k, version=version, start=start, round_=round_):
                start.wait()
                return apps[k].put(url, json={"lanes": lanes(1.0 + k + round_ / 100), "base_version": version})

            results = list(pool.map(save, (0, 1)))
            statuses = sorted(r.status_code for r in results)
            both.append(statuses)
    assert all(s == [200, 409] for s in both), both


@pytest.mark.slow  # ~0.7 s
def test_a_second_app_waits_for_the_lock_rather_than_skipping_it(tree):
    from klane.app.saving import TreeWriteLock

    client = client_for(tree)
    url = f"/api/frames/{TS['unlabelled']}/label"
    version = client.get(url).json()["version"]
    held = TreeWriteLock(tree)  # another app's save under way
    held.__enter__()
    answers = []
    thread = threading.Thread(
        target=lambda: answers.append(client.put(url, json={"lanes": lanes(1.0), "base_version": version}))
    )
    thread.start()
    time.sleep(0.5)
    assert not answers  # still waiting
    held.__exit__(None, None, None)
    thread.join(timeout=30)
    assert answers[0].status_code == 200


# ---- item 4: a save writes all its files or none -------------------------------------------------------------------


def _mount(target, options: str) -> None:
    target.mkdir(parents=True, exist_ok=True)
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(target)], capture_output=True, check=False)
    if r.returncode:
        pytest.skip(f"cannot mount a tmpfs here ({r.stderr.decode().strip()})")


@contextmanager
def mounted_copy(src, where, free_kb: int | None = None, read_only: bool = False):
    """A copy of the tree ``src`` on its own tmpfs: with about ``free_kb`` KiB free, or read-only."""
    _mount(where, "size=64m")
    try:
        root = where / "KLane"
        shutil.copytree(src, root)
        if free_kb is not None:
            filler = where / "filler"
            with open(filler, "wb", buffering=0) as f:  # unbuffered: closing must not flush into the full disk
                try:
                    while True:
                        f.write(b"\0" * 65536)
                        f.flush()
                except OSError:
                    pass
            with open(filler, "r+b") as f:
                f.truncate(max(0, filler.stat().st_size - free_kb * 1024))
        if read_only:
            r = subprocess.run(["mount", "-o", "remount,ro", str(where)], capture_output=True, check=False)
            if r.returncode:
                pytest.skip("cannot remount read-only")
        yield root
    finally:
        subprocess.run(["umount", str(where)], check=False, capture_output=True)


def test_a_label_save_on_a_full_disk_changes_nothing_and_the_next_save_works(snapshot, tree, tmp_path):
    with mounted_copy(tree, tmp_path / "disk", free_kb=200) as root:  # room for the label, not its 2 MB image
        client = client_for(root)
        url = f"/api/frames/{TS['train_a']}/label"
        version = client.get(url).json()["version"]
        before = snapshot(root)
        res = client.put(url, json={"lanes": lanes(1.0), "base_version": version})
        detail = one_line(res)
        assert res.status_code == 507 and "No space left" in detail and "bev_image_label" in detail, detail
        assert "nothing was written" in detail
        assert snapshot(root) == before  # the label pickle too: all or none
        assert client.get(url).json()["version"] == version  # so the next save is not a wrong 409
        (tmp_path / "disk" / "filler").unlink()
        res = client.put(url, json={"lanes": lanes(1.0), "base_version": version})
        assert res.status_code == 200, res.text


def test_saves_on_a_read_only_tree_answer_a_json_detail(snapshot, tree, tmp_path):
    with mounted_copy(tree, tmp_path / "ro", read_only=True) as root:
        client = client_for(root)
        before = snapshot(root)
        label = f"/api/frames/{TS['train_a']}/label"
        res = client.put(label, json={"lanes": lanes(1.0), "base_version": client.get(label).json()["version"]})
        assert res.status_code == 403 and "Read-only" in one_line(res) and "bev_tensor_label" in one_line(res)
        calib = client.get("/api/sequences/seq_1/calib").json()
        values = {k: getattr(CALIB, k) for k in ("fx", "fy", "px", "py", "roll", "pitch", "yaw", "x", "y", "z")}
        res = client.put(
            "/api/sequences/seq_1/calib", json={"values": {**values, "yaw": 1.0}, "base_version": calib["version"]}
        )
        assert res.status_code == 403 and "calib_seq.txt" in one_line(res) and "Read-only" in one_line(res)
        cond = client.get(f"/api/frames/{TS['test_a']}/conditions").json()
        res = client.put(
            f"/api/frames/{TS['test_a']}/conditions",
            json={"num_lanes": 2, "conditions": ["occ1"], "base_version": cond["version"]},
        )
        assert res.status_code == 403 and "description_frames_test.txt" in one_line(res)
        desc = client.get("/api/descriptions").json()
        res = client.put("/api/descriptions", json={"text": desc["text"], "base_version": desc["version"]})
        assert res.status_code == 403 and "description_frames_test.txt" in one_line(res)
        assert snapshot(root) == before


def test_a_calibration_save_on_a_full_disk_leaves_no_backup_behind(snapshot, tree, tmp_path):
    with mounted_copy(tree, tmp_path / "disk", free_kb=0) as root:
        client = client_for(root)
        calib = client.get("/api/sequences/seq_1/calib").json()
        before = snapshot(root)
        values = {k: getattr(CALIB, k) for k in ("fx", "fy", "px", "py", "roll", "pitch", "yaw", "x", "y", "z")}
        res = client.put(
            "/api/sequences/seq_1/calib", json={"values": {**values, "yaw": 1.0}, "base_version": calib["version"]}
        )
        assert res.status_code == 507 and "calib_seq.txt" in one_line(res)
        assert snapshot(root) == before


# ---- the temp files a killed app left -----------------------------------------------------------------------------


def test_the_app_removes_only_its_own_temp_files_at_start(tree):
    folder = tree / "train" / "seq_1" / "bev_tensor_label"
    ours = [
        folder / f".bev_tensor_label_{TS['train_a']}.pickle.k2j4x9q0.tmp",
        tree / "train" / "seq_1" / "bev_image_label" / f".bev_image_label_{TS['train_a']}.pickle.0a1b2c3d.tmp",
        tree / ".description_frames_test.txt.abcd_123.tmp",
        tree / "train" / "seq_1" / ".calib_seq.txt.1.bak.qwertyui.tmp",
    ]
    kept = [folder / ".notes.tmp", folder / ".mine.abcdefgh.tmp", tree / "train" / "seq_1" / "calib.abcdefgh.tmp"]
    for path in ours + kept:
        path.write_bytes(b"left by a kill")
    client_for(tree)
    assert [p for p in ours if p.exists()] == []
    assert all(p.read_bytes() == b"left by a kill" for p in kept)


# ---- item 10: stalled uploads and piles of connections ---------------------------------------------------------


@contextmanager
def served(app, **settings):
    """The app served by uvicorn with klane app's settings (``server_config``), in a thread."""
    import uvicorn

    from klane.app.server import server_config
    from tests.app.live import free_port

    port = free_port()
    server = uvicorn.Server(server_config(app, "127.0.0.1", port, **settings))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 20
    while not server.started:
        assert time.monotonic() < deadline and thread.is_alive(), "the app server did not start"
        time.sleep(0.02)
    try:
        yield port
    finally:
        server.should_exit = True
        thread.join(timeout=10)


def closed_by_server(sock: socket.socket, trickle: bytes = b"", within_s: float = 15.0) -> bytes | None:
    """Send ``trickle`` a byte at a time (0.2 s apart) until the server closes; what it answered, or None if it
    kept the connection open for ``within_s``."""
    sock.settimeout(0.2)
    got = b""
    deadline = time.monotonic() + within_s
    i = 0
    while time.monotonic() < deadline:
        try:
            if i < len(trickle):
                sock.sendall(trickle[i : i + 1])
                i += 1
            data = sock.recv(4096)
            if not data:
                return got
            got += data
        except TimeoutError:
            continue
        except (BrokenPipeError, ConnectionResetError):
            return got
    return None


@pytest.mark.slow
def test_a_slowly_sent_header_is_cut_off(tree):
    from klane.app.server import create_app

    with served(create_app(tree), header_timeout_s=1.0) as port:
        with socket.create_connection(("127.0.0.1", port)) as sock:
            head = b"GET /api/info HTTP/1.1\r\nHost: 127.0.0.1\r\nX-Slow: " + b"a" * 200
            assert closed_by_server(sock, head) is not None, "a header sent a byte every 0.2 s was never cut off"
        with socket.create_connection(("127.0.0.1", port)) as sock:  # sending nothing at all
            assert closed_by_server(sock) is not None
        import httpx

        assert httpx.get(f"http://127.0.0.1:{port}/api/info", timeout=5).status_code == 200


@pytest.mark.slow
def test_a_stalled_body_gets_408_and_the_connection_is_closed(snapshot, tree):
    from klane.app.server import create_app

    before = snapshot(tree)
    head = b"PUT /api/sequences/seq_1/calib HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json\r\n"
    with served(create_app(tree, body_timeout_s=1.0)) as port, socket.create_connection(("127.0.0.1", port)) as sock:
        sock.sendall(head + b'Content-Length: 1000\r\n\r\n{"values": {')  # 1000 bytes announced, 12 sent
        reply = closed_by_server(sock)
    assert reply is not None and reply.startswith(b"HTTP/1.1 408"), reply
    assert b"request body not received" in reply
    assert snapshot(tree) == before


@pytest.mark.slow
def test_open_connections_are_bounded_and_the_app_stays_reachable(tree):
    from klane.app.server import create_app

    with served(create_app(tree), header_timeout_s=2.0, max_connections=8) as port:
        socks = [socket.create_connection(("127.0.0.1", port)) for _ in range(30)]
        try:
            time.sleep(0.5)
            open_ = []
            for sock in socks:
                sock.settimeout(0.05)
                try:
                    open_.append(sock.recv(1) != b"")
                except TimeoutError:
                    open_.append(True)
            assert sum(open_) <= 8, f"{sum(open_)} of 30 idle connections held open"
            time.sleep(3)  # past the head deadline: the idle ones are freed
            import httpx

            assert httpx.get(f"http://127.0.0.1:{port}/api/info", timeout=5).status_code == 200
        finally:
            for sock in socks:
                sock.close()
