"""Tiny pickles that ask for unbounded memory or raise raw errors, built here opcode by
opcode as a hostile user would. Each is refused by the restricted unpickler before it builds anything big: a
ValueError naming the file (exit 2 / 1 from the CLI, a JSON detail from the app), no traceback, memory bounded
(traced with tracemalloc, which numpy reports its array buffers to), the tree unchanged. Real pickles of every
protocol still load.
"""

from __future__ import annotations

import pickle
import struct
import tracemalloc

import numpy as np
import pytest

from klane.cli import main
from klane.io import read_label, read_pillars, write_label

# ---- a small pickle assembler (protocol 2 opcodes) ----------------------------------------------------------------
PROTO2, STOP, REDUCE, BUILD, MARK, TUPLE = b"\x80\x02", b".", b"R", b"b", b"(", b"t"
TUPLE1, TUPLE2, TUPLE3, TRUE, FALSE, NONE, POP = b"\x85", b"\x86", b"\x87", b"\x88", b"\x89", b"N", b"0"
RECONSTRUCT = ("numpy._core.multiarray", "_reconstruct")


def glob(module: str, name: str) -> bytes:
    return b"c" + f"{module}\n{name}\n".encode()


def text(value: str) -> bytes:
    data = value.encode("utf-8")
    return b"X" + struct.pack("<I", len(data)) + data


def integer(n: int) -> bytes:
    if -(2**31) <= n < 2**31:
        return b"J" + struct.pack("<i", n)
    data = n.to_bytes((n.bit_length() + 8) // 8, "little", signed=True)
    return b"\x8a" + bytes([len(data)]) + data


def put(k: int) -> bytes:
    return b"q" + bytes([k])


def get(k: int) -> bytes:
    return b"h" + bytes([k])


def call(func: bytes, *args: bytes) -> bytes:
    return func + MARK + b"".join(args) + TUPLE + REDUCE


def dtype(spec: str, state: tuple | None = None) -> bytes:
    out = call(glob("numpy", "dtype"), text(spec), FALSE, TRUE)
    if state is not None:
        order, flags = state
        out += MARK + integer(3) + text(order) + NONE * 3 + integer(-1) * 2 + integer(flags) + TUPLE + BUILD
    return out


def hex_bomb(levels: int, start: int = 1024) -> bytes:
    """_codecs.encode(... _codecs.encode(_codecs.encode('aa...', 'latin1'), 'hex') ..., 'hex'): doubles per level."""
    expr = get(0) + MARK + text("a" * start) + text("latin1") + TUPLE + REDUCE
    for _ in range(levels):
        expr = get(0) + MARK + expr + text("hex") + TUPLE + REDUCE
    return PROTO2 + glob("_codecs", "encode") + put(0) + POP + expr + STOP


def object_array(n: int) -> bytes:
    """_reconstruct(ndarray, (n,), dtype('O8')): n slots filled with None, from 100 bytes."""
    return PROTO2 + call(glob(*RECONSTRUCT), glob("numpy", "ndarray"), integer(n) + TUPLE1, dtype("O8")) + STOP


def huge_array(n: int) -> bytes:
    return PROTO2 + call(glob(*RECONSTRUCT), glob("numpy", "ndarray"), integer(n) + TUPLE1, dtype("f8")) + STOP


def flagged_void(flags: int) -> bytes:
    """An array of a void dtype whose state sets the object flags (numpy then reads its bytes as object pointers)."""
    array = call(glob(*RECONSTRUCT), glob("numpy", "ndarray"), integer(0) + TUPLE1, text("b"))
    state = MARK + integer(1) + integer(2) + TUPLE1 + dtype("V8", ("|", flags)) + FALSE + text("A" * 16) + TUPLE
    return PROTO2 + array + state + BUILD + STOP


def unknown_codec() -> bytes:
    return PROTO2 + call(glob("_codecs", "encode"), text("x"), text("no-such-codec")) + STOP


CASES = {
    "hex bomb": (lambda: hex_bomb(16), "latin1"),
    "object array": (lambda: object_array(20_000_000), "Python objects"),
    "huge float array": (lambda: huge_array(10**9), "refused before building it"),
    "flags 0x01": (lambda: flagged_void(0x01), "Python objects"),
    "flags 0x03": (lambda: flagged_void(0x03), "Python objects"),
    "unknown codec": (unknown_codec, "no-such-codec"),
}


def traced_peak(fn) -> tuple[object, int]:
    """(what fn returned or raised, peak traced bytes while it ran)."""
    tracemalloc.start()
    try:
        try:
            result = fn()
        except Exception as exc:  # noqa: BLE001
            result = exc
        return result, tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


@pytest.mark.parametrize("case", list(CASES))
def test_crafted_label_is_refused_naming_the_file_with_bounded_memory(tmp_path, case):
    make, fragment = CASES[case]
    path = tmp_path / "bev_tensor_label_000000000000001.pickle"
    path.write_bytes(make())
    assert path.stat().st_size < 2000
    error, peak = traced_peak(lambda: read_label(path))
    assert isinstance(error, ValueError), error
    message = str(error)
    assert message.startswith(str(path)) and "\n" not in message and fragment in message, message
    assert peak < 8 << 20, f"{case}: {peak / 2**20:.0f} MiB traced"


def test_a_crafted_pillar_tensor_is_refused_too(tmp_path):
    path = tmp_path / "bev_tensor_000000000000001.pickle"
    path.write_bytes(hex_bomb(16))
    error, peak = traced_peak(lambda: read_pillars(path))
    assert isinstance(error, ValueError) and str(error).startswith(str(path))
    assert peak < 8 << 20


@pytest.mark.parametrize("protocol", [2, 4, 5])
def test_real_pickles_of_every_protocol_still_load(tmp_path, protocol):
    from klane.geometry.labels import rasterize_polylines

    label = rasterize_polylines({1: np.array([[5.0, 0.5], [40.0, 1.0]])})
    path = tmp_path / "label.pickle"
    write_label(path, label)
    path.write_bytes(pickle.dumps(label, protocol=protocol))
    assert np.array_equal(read_label(path), label)
    pillars = np.random.default_rng(0).random((1, 20736, 32, 7)).astype(np.float32)
    indices = np.zeros((1, 20736, 3), np.int32)
    path.write_bytes(pickle.dumps((pillars, indices), protocol=protocol))
    got, _ = read_pillars(path)
    assert np.array_equal(got, pillars[0]) and type(got) is np.ndarray


@pytest.mark.slow  # ~2.7 s
@pytest.mark.parametrize("case", ["hex bomb", "unknown codec", "flags 0x03"])
def test_evaluate_and_check_name_the_crafted_label(snapshot, sim_tree, tmp_path, capsys, case):
    import shutil

    data = tmp_path / "data"
    shutil.copytree(sim_tree, data)
    label = min(data.glob("test/*.pickle"))
    label.write_bytes(CASES[case][0]())
    preds = tmp_path / "preds"
    assert main(["heuristic", "--data-root", str(data), "--out", str(preds)]) == 0
    capsys.readouterr()
    before = snapshot(data)
    assert main(["evaluate", "--data-root", str(data), "--pred-dir", str(preds)]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and err.count("\n") == 1 and str(label) in err, err
    assert main(["check", str(data), "--no-progress"]) == 1
    out = capsys.readouterr().out
    assert "Traceback" not in out and any(label.name in line and "pickle" in line for line in out.splitlines())
    assert snapshot(data) == before


@pytest.mark.slow  # ~0.7 s
def test_the_app_answers_a_crafted_label_with_a_json_detail(tmp_path):
    from fastapi import testclient as fastapi_testclient

    from klane.app.server import create_app
    from klane.sim import generate

    root = tmp_path / "tree"
    generate(root, frames=2, seed=0, preset="small", pcd_format="binary", camera=False)
    label = next(root.rglob("bev_tensor_label_*.pickle"))
    ts = label.stem.rsplit("_", 1)[1]
    client = fastapi_testclient.TestClient(create_app(root), base_url="http://127.0.0.1:8765")
    for case in ("flags 0x03", "hex bomb", "object array"):
        label.write_bytes(CASES[case][0]())
        res = client.get(f"/api/frames/{ts}/label")
        detail = res.json()["detail"]
        assert 400 <= res.status_code < 500 and label.name in detail and "\n" not in detail, (case, res.text)
