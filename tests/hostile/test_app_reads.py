"""The app's reads of the tree are bounded and never block (issue 26, item 3, app side).

- every label, label image, calibration, description and sidecar file is hashed in chunks under klane.io's limit
  for its kind: an oversized (sparse) file is refused with one line before it is read, so a GET allocates nothing
  like its size;
- a FIFO where a file is expected (calib_seq.txt, a label, the description file) is refused at once, never read:
  a save does not block holding the write lock;
- a save stuck inside this app (the thread-side lock) makes the next one wait at most ``LOCK_WAIT_S`` and answer
  503 with a message, as a save of another app on the tree does.
"""

from __future__ import annotations

import os
import threading
import tracemalloc

import pytest
from fastapi.testclient import TestClient

from klane.io import vertices as VX
from tests.app import conftest as app_fixtures
from tests.app.tree import CALIB, TS

LOCAL = "http://127.0.0.1:8765"
_tree_template, tree = app_fixtures._tree_template, app_fixtures.tree

SPARSE_BYTES = 256 << 20  # far above every limit; sparse, so it costs no disk
ALLOWED_PEAK = 16 << 20  # what a GET may allocate at most while refusing it


def client_for(root):
    from klane.app.server import create_app

    return TestClient(create_app(root), base_url=LOCAL)


def one_line(res) -> str:
    detail = res.json()["detail"]
    assert isinstance(detail, str) and "\n" not in detail and "Traceback" not in detail, detail
    return detail


def calib_body() -> dict:
    values = {k: getattr(CALIB, k) for k in ("fx", "fy", "px", "py", "roll", "pitch", "yaw", "x", "y", "z")}
    return {"values": values, "base_version": "absent"}


def tree_file(root, kind: str):
    ts = TS["train_a"]
    return {
        "label": root / "train" / "seq_1" / "bev_tensor_label" / f"bev_tensor_label_{ts}.pickle",
        "bev_image_label": root / "train" / "seq_1" / "bev_image_label" / f"bev_image_label_{ts}.pickle",
        "calib": root / "train" / "seq_1" / "calib_seq.txt",
        "vertices": VX.vertices_path(root, "seq_1", ts),
        "descriptions": root / "description_frames_test.txt",
    }[kind]


def refusal(res) -> str:
    """The one-line refusal of a read: the error answered, or the problem a frame's details list (a test frame's
    description line is a problem of the frame, which still shows)."""
    if res.status_code == 200:
        return "; ".join(res.json()["problems"])
    assert res.status_code == 422, (res.status_code, res.text[:200])
    return one_line(res)


def within(seconds: float, call):
    """``call()``'s result, or a failure when it has not returned in ``seconds`` (a blocked read)."""
    out: list = []
    thread = threading.Thread(target=lambda: out.append(call()), daemon=True)
    thread.start()
    thread.join(seconds)
    assert out, f"no answer within {seconds} s: the request blocks"
    return out[0]


REQUESTS = {  # what reads each kind
    "label": [f"/api/frames/{TS['train_a']}", f"/api/frames/{TS['train_a']}/label"],
    "bev_image_label": [f"/api/frames/{TS['train_a']}", f"/api/frames/{TS['train_a']}/label"],
    "calib": [f"/api/frames/{TS['train_a']}"],
    "vertices": [f"/api/frames/{TS['train_a']}/label"],
    "descriptions": ["/api/descriptions", f"/api/frames/{TS['test_a']}"],
}


@pytest.mark.parametrize("kind", sorted(REQUESTS))
def test_an_oversized_sparse_file_is_refused_before_it_is_read(tree, kind, monkeypatch):
    from klane.app.state import AppState

    monkeypatch.setattr(AppState, "prefetch", lambda *args: None)  # no BEV drawn beside the measured request
    client = client_for(tree)
    path = tree_file(tree, kind)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "wb") as f:
        f.truncate(SPARSE_BYTES)
    for url in REQUESTS[kind]:
        tracemalloc.start()
        try:
            res = client.get(url)
            peak = tracemalloc.get_traced_memory()[1]
        finally:
            tracemalloc.stop()
        assert path.name in refusal(res) and "bytes" in refusal(res), (url, res.text[:300])
        assert peak < ALLOWED_PEAK, f"{url}: {peak / 2**20:.0f} MiB allocated for a refused {kind} file"


@pytest.mark.parametrize("kind", ["label", "calib", "descriptions"])
def test_a_fifo_in_place_of_a_file_is_refused_without_blocking(tree, kind):
    client = client_for(tree)
    path = tree_file(tree, kind)
    path.unlink()
    os.mkfifo(path)  # nothing ever writes to it: a read would wait forever
    for url in REQUESTS[kind]:
        res = within(10, lambda url=url: client.get(url))
        assert "not a regular file" in refusal(res), (url, res.text[:300])
    if kind == "calib":  # the save checks the file's version under the write lock: it must not block there
        res = within(10, lambda: client.put("/api/sequences/seq_1/calib", json=calib_body()))
        assert res.status_code == 422 and "not a regular file" in one_line(res), res.text
        os.unlink(path)  # the next save gets the lock at once: the refused one did not keep it
        res = within(10, lambda: client.put("/api/sequences/seq_1/calib", json=calib_body()))
        assert res.status_code == 200, res.text


def test_a_save_stuck_in_this_app_gives_the_next_save_503_not_a_hang(tree, monkeypatch):
    from klane.app import saving

    monkeypatch.setattr(saving, "LOCK_WAIT_S", 0.2)
    client = client_for(tree)
    lock = client.app.state.klane.write_lock
    stuck = threading.Event()
    release = threading.Event()

    def stuck_save():
        with lock:  # a save of this app that does not return (a blocked read, a slow disk)
            stuck.set()
            release.wait(30)

    holder = threading.Thread(target=stuck_save, daemon=True)
    holder.start()
    assert stuck.wait(5)
    try:
        res = within(10, lambda: client.put("/api/sequences/seq_1/calib", json=calib_body()))
    finally:
        release.set()
        holder.join(5)
    assert res.status_code == 503, res.text
    assert "try again" in one_line(res)
