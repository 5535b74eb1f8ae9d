"""An option out of its range is refused with the config's one rule (klane.config.check_field), in one line with exit
status 2, before torch is imported: in a fresh interpreter, torch is not in sys.modules when the error is printed."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

CASES = [
    (["eval", "--max-frames", "-2", "--ckpt", "x.pt", "--data-root", "."], "--max-frames -2: expected an integer >= 1"),
    (["eval", "--batch-size", "0", "--ckpt", "x.pt", "--data-root", "."], "--batch-size 0: expected an integer >= 1"),
    (["eval", "--workers", "-1", "--ckpt", "x.pt", "--data-root", "."], "--workers -1: expected an integer >= 0"),
    (["train", "--config", "demo", "--epochs", "0"], "--epochs 0: expected an integer >= 1"),
    (["train", "--config", "demo", "--dist-timeout", "0"], "--dist-timeout 0.0: expected a positive number of seconds"),
    (["train", "--config", "demo", "--set", "train.batch_size=0"], "train.batch_size=0: expected an integer >= 1"),
    (["heuristic", "--data-root", ".", "--out", "o", "--workers", "-3"], "--workers -3: expected an integer >= 0"),
]

CODE = """
import contextlib, io, json, sys
from klane.cli import main
out = []
for argv in json.loads(sys.argv[1]):
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        rc = main(argv)
    out.append([rc, err.getvalue(), "torch" in sys.modules])
print(json.dumps(out))
"""


@pytest.mark.slow  # ~1 s: one fresh interpreter for all the cases
def test_out_of_range_options_fail_before_torch_is_imported(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-c", CODE, json.dumps([argv for argv, _ in CASES])],
        cwd=tmp_path,
        check=False,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    got = json.loads(proc.stdout.strip().splitlines()[-1])
    for (argv, message), (rc, err, torch_loaded) in zip(CASES, got, strict=True):
        assert rc == 2, (argv, err)
        assert message in err and len(err.strip().splitlines()) == 1, (argv, err)
        assert not torch_loaded, f"{argv}: torch was imported before the error"
