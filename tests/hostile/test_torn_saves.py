"""A label save killed at any point (issue 26 item 4, issue 28 item 4): after the next start of the app the
frame's three files (label pickle, label image, vertices sidecar) are all the old ones or all the new ones, and
no temp file of the save is left.

The kills are real SIGKILLs of a forked process doing the app's save (klane.app.saving.save_label_files, under the
tree lock, as the save route runs it). An audit hook (sys.addaudithook, installed in the child only: nothing in
klane or in a tree can set it) counts the file system calls on the tree (open, link, rename, remove, chmod) and
kills the process at the k-th, for every k the save makes; other tests kill it halfway through writing a file.
"""

from __future__ import annotations

import os
import signal
import sys
from pathlib import Path

import pytest

import klane.io
import klane.labels
from klane.io import vertices as VX
from tests.app import conftest as app_fixtures
from tests.app.tree import SEQ, TS
from tests.hostile.test_app import client_for

_tree_template, tree = app_fixtures._tree_template, app_fixtures.tree
FRAME = "train_a"
FS_EVENTS = {"open", "os.rename", "os.link", "os.remove", "os.chmod", "os.mkdir"}


def _files(root: Path, key: str = FRAME) -> list[Path]:
    paths = klane.io.frame_paths(root, SEQ[key], TS[key], "train")
    return [paths["label"], paths["bev_image_label"], VX.vertices_path(root, SEQ[key], TS[key])]


def _read(paths: list[Path]) -> tuple:
    return tuple(p.read_bytes() if p.exists() else None for p in paths)


def _save(client, key: str, y: float) -> None:
    url = f"/api/frames/{TS[key]}/label"
    version = client.get(url).json()["version"]
    res = client.put(
        url,
        json={"lanes": {"2": [[3.0, y], [40.0, y]], "3": [[3.0, y - 3.5], [40.0, y - 3.5]]}, "base_version": version},
    )
    assert res.status_code == 200, res.text


def _arguments(root: Path, key: str = FRAME) -> tuple:
    """What the save route passes to save_label_files for the frame's current files (to save them again)."""
    paths = klane.io.frame_paths(root, SEQ[key], TS[key], "train")
    sidecar = VX.vertices_path(root, SEQ[key], TS[key])
    import json

    lanes = {int(k): v for k, v in json.loads(sidecar.read_text())["lanes"].items()}
    return (
        paths,
        klane.io.read_label(paths["label"]),
        klane.io.read_bev_image_label(paths["bev_image_label"]),
        (sidecar, TS[key], lanes),
    )


@pytest.fixture
def old_and_new(tree):
    """The tree with the frame saved once (old), and the files and save arguments of a second save (new); the tree
    is left holding the old files."""
    client = client_for(tree)
    _save(client, FRAME, 1.0)
    old = _read(_files(tree))
    _save(client, FRAME, 2.5)
    new = _read(_files(tree))
    args = _arguments(tree)
    for path, data in zip(_files(tree), old):
        path.write_bytes(data)
    assert old != new and all(old) and all(new)
    return tree, old, new, args


def _leftovers(root: Path) -> list[str]:
    """Hidden temp files and journals klane may have left anywhere in the tree."""
    found = []
    for dirpath, _, names in os.walk(root):
        found += [
            os.path.join(dirpath, n) for n in names if n.startswith(".") and (n.endswith(".tmp") or "journal" in n)
        ]
    return sorted(found)


def _killed_save(root: Path, args: tuple, at: int | None, mid_write: str | None = None) -> int | list[str]:
    """Fork a child that runs the app's save of ``args`` under the tree lock, SIGKILLed at its ``at``-th file
    system call on the tree (None: never), or halfway through writing the file whose name starts with
    ``mid_write``. Returns -signal, or (when it was not killed) the calls it made ("event name")."""
    read, write = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: never returns
        os.close(read)
        try:
            from klane.app import saving

            calls = []
            tree = str(root)

            def hook(event, hook_args):
                if event in FS_EVENTS and hook_args and isinstance(hook_args[0], str) and hook_args[0].startswith(tree):
                    calls.append(f"{event} {Path(hook_args[0]).name}")
                    if len(calls) == at:
                        os.kill(os.getpid(), signal.SIGKILL)

            if mid_write is not None:
                from klane.io import pickles

                real = pickles.pickle

                class HalfThenKill:
                    HIGHEST_PROTOCOL = real.HIGHEST_PROTOCOL

                    @staticmethod
                    def dump(obj, f, protocol=None):
                        data = real.dumps(obj, protocol=protocol)
                        name = Path(os.readlink(f"/proc/self/fd/{f.fileno()}")).name
                        if name.lstrip(".").startswith(mid_write):
                            f.write(data[: len(data) // 2])
                            f.flush()
                            os.kill(os.getpid(), signal.SIGKILL)
                        f.write(data)

                pickles.pickle = HalfThenKill
            paths, label, image, vertices = args
            sys.addaudithook(hook)
            with saving.TreeWriteLock(root):
                saving.save_label_files(paths, label, image, vertices, root=root)
            os.write(write, ("\n".join(calls) + "\nDONE").encode())
        except BaseException:  # noqa: BLE001 - the child reports any failure to the parent
            import traceback

            os.write(write, traceback.format_exc().encode())
        finally:
            os._exit(0)
    os.close(write)
    _, status = os.waitpid(pid, 0)
    with os.fdopen(read, "rb") as f:
        out = f.read()
    if os.WIFSIGNALED(status):
        return -os.WTERMSIG(status)
    assert out.endswith(b"\nDONE"), out.decode()
    return out.decode().split("\n")[:-1]


def _restart(root: Path) -> None:
    from klane.app.saving import start_up

    start_up(root)  # what create_app does before it reads the tree


def _all_old_or_all_new(root: Path, old: tuple, new: tuple) -> str:
    now = _read(_files(root))
    if now == old:
        return "old"
    if now == new:
        return "new"
    which = ["old" if n == o else "new" if n == w else "other" for n, o, w in zip(now, old, new)]
    return "mixed: " + ", ".join(f"{p.parent.name}/{p.name} {w}" for p, w in zip(_files(root), which))


def test_a_kill_between_the_renames_is_finished_at_the_next_start(old_and_new):
    """The issue's case: the label pickle renamed in, the label image and vertices not yet. The old start deleted
    the kept old versions as stale temps, so the frame kept a new label beside an old label image."""
    root, old, new, args = old_and_new
    calls = _killed_save(root, args, at=None)
    first = next(i for i, call in enumerate(calls) if call.startswith("os.rename ."))  # the label's rename
    for path, data in zip(_files(root), old):
        path.write_bytes(data)
    assert _killed_save(root, args, at=first + 2) == -signal.SIGKILL  # killed at the call after it
    now = _read(_files(root))
    assert now[0] == new[0] and now[1] == old[1], "the kill did not land between the renames"
    _restart(root)
    assert _all_old_or_all_new(root, old, new) == "new"
    assert _leftovers(root) == []


@pytest.mark.slow  # ~40 forks
def test_a_label_save_killed_at_every_file_system_call_is_all_old_or_all_new_after_a_restart(old_and_new):
    root, old, new, args = old_and_new
    calls = len(_killed_save(root, args, at=None))
    assert _all_old_or_all_new(root, old, new) == "new" and _leftovers(root) == []
    assert calls >= 12  # three temps written, kept versions linked, the journal, three renames, removals
    outcomes = {}
    for at in range(1, calls + 1):
        for path, data in zip(_files(root), old):
            path.write_bytes(data)
        assert _killed_save(root, args, at=at) == -signal.SIGKILL, f"call {at} of {calls} was not reached"
        _restart(root)
        outcomes[at] = _all_old_or_all_new(root, old, new)
        assert not outcomes[at].startswith("mixed"), (at, outcomes[at])
        assert _leftovers(root) == [], (at, _leftovers(root))
    assert set(outcomes.values()) == {"old", "new"}, outcomes  # kills before the journal undo it, after finish it


@pytest.mark.parametrize("which", ["bev_tensor_label_", "bev_image_label_"])
def test_a_kill_halfway_through_writing_a_file_leaves_the_old_files_and_no_temp(old_and_new, which):
    """A kill while the label (or label image) is being written: the tree is as it was and the next start removes
    the half-written temp (the old code wrote through a temp of the temp, ``..<name>.<8>.tmp.<8>.tmp``, that
    nothing removed)."""
    root, old, _, args = old_and_new
    assert _killed_save(root, args, at=None, mid_write=which) == -signal.SIGKILL
    assert _read(_files(root)) == old
    assert _leftovers(root), "the kill left no temp: it did not land in the write"
    _restart(root)
    assert _read(_files(root)) == old
    assert _leftovers(root) == []


def test_an_older_klanes_temp_of_a_temp_is_removed_at_start(tree):
    folder = tree / "train" / "seq_1" / "bev_image_label"
    inner = folder / f"..bev_image_label_{TS[FRAME]}.pickle.0a1b2c3d.tmp.x9y8z7w6.tmp"
    inner.write_bytes(b"half")
    not_ours = folder / "..notes.0a1b2c3d.tmp.x9y8z7w6.tmp"
    not_ours.write_bytes(b"mine")
    _restart(tree)
    assert not inner.exists() and not_ours.read_bytes() == b"mine"


@pytest.mark.slow  # ~0.8 s
def test_a_torn_save_is_finished_by_a_real_app_start_and_the_app_serves_the_new_label(old_and_new):
    root, old, new, args = old_and_new
    calls = _killed_save(root, args, at=None)
    last = max(i for i, call in enumerate(calls) if call.startswith("os.rename ."))  # the vertices' rename
    for path, data in zip(_files(root), old):
        path.write_bytes(data)
    assert _killed_save(root, args, at=last + 1) == -signal.SIGKILL  # killed just before it
    now = _read(_files(root))
    assert now[0] == new[0] and now[2] == old[2], "the kill did not land before the last rename"
    client = client_for(root)  # create_app: finishes the save before it indexes the tree
    assert _all_old_or_all_new(root, old, new) == "new"
    body = client.get(f"/api/frames/{TS[FRAME]}/label").json()
    assert body["vertices"] == "saved" and _leftovers(root) == []


def test_a_journal_naming_files_outside_the_tree_is_not_followed(tree, tmp_path):
    """A tree from someone else may ship a journal: one naming a path out of the tree moves nothing there."""
    outside = tmp_path / "outside"
    outside.mkdir()
    victim = outside / "precious.txt"
    victim.write_text("keep me")
    (outside / ".precious.txt.0a1b2c3d.tmp").write_text("replacement")
    journal = tree / ".klane-journal.0a1b2c3d.json"
    import json

    journal.write_text(
        json.dumps(
            {
                "format": "klane-journal-1",
                "files": [
                    {
                        "target": "../outside/precious.txt",
                        "temp": ".precious.txt.0a1b2c3d.tmp",
                        "size": 11,
                        "sha256": "0" * 64,
                        "keep": None,
                        "new": False,
                    }
                ],
            }
        )
    )
    from klane.journal import recover

    result = recover(tree)
    assert victim.read_text() == "keep me" and (outside / ".precious.txt.0a1b2c3d.tmp").exists()
    assert result[0].action == "left" and "not a path inside the tree" in result[0].reason
    assert journal.exists()


# ---- klane check: the label image against the label, and a torn save's journal ------------------------------------


def _kill_between_renames(root: Path, old: tuple, args: tuple) -> None:
    calls = _killed_save(root, args, at=None)
    first = next(i for i, call in enumerate(calls) if call.startswith("os.rename ."))
    for path, data in zip(_files(root), old):
        path.write_bytes(data)
    assert _killed_save(root, args, at=first + 2) == -signal.SIGKILL


@pytest.mark.slow  # ~2 s
def test_check_reports_a_torn_save_and_the_cells_its_label_image_disagrees_on(old_and_new, monkeypatch, capsys):
    """Before: `klane check` said OK though the label image and the label disagreed on 190 cells. With another
    writer holding the tree lock, check only reports the torn save and the cells; otherwise it finishes the save
    first, as any writer of the tree would, and says so."""
    import fcntl

    from klane.cli import main

    root, old, new, args = old_and_new
    _kill_between_renames(root, old, args)
    monkeypatch.chdir(root.parent)
    monkeypatch.setattr("klane.io.check.CHECK_LOCK_WAIT_S", 0.2)
    held = os.open(root, os.O_RDONLY)  # another writer's save under way
    fcntl.flock(held, fcntl.LOCK_EX)
    try:
        assert main(["check", "KLane", "--no-progress"]) == 1
    finally:
        os.close(held)
    out = capsys.readouterr().out
    line = next(line for line in out.splitlines() if TS[FRAME] in line and "disagree" in line)
    differ = int(line.split("bev_image_label_")[1].split(": ")[1].split(" of ")[0])
    counted = klane.labels.count_label_image(klane.io.read_bev_image_label(_files(root)[1]))
    assert differ == int((counted != klane.io.read_label(_files(root)[0])).sum()) > 0
    assert "a save cut short (1 of 3 file(s) renamed in" in out and "will roll it forward" in out
    main(["check", "KLane", "--no-progress"])  # the app's small tree has other problems (3722-point clouds)
    out = capsys.readouterr().out
    assert "disagree" not in out and "rolled forward by this check" in out, out
    assert _all_old_or_all_new(root, old, new) == "new" and _leftovers(root) == []
    main(["check", "KLane", "--no-progress"])
    assert "cut short" not in capsys.readouterr().out


@pytest.mark.slow  # ~1.8 s (the check reads the clouds)
def test_check_names_a_label_saved_without_its_image(tree, monkeypatch, capsys):
    from klane.cli import main

    paths = klane.io.frame_paths(tree, SEQ[FRAME], TS[FRAME], "train")
    label = klane.io.read_label(paths["label"])
    moved = klane.labels.rasterize_polylines({1: [[3.0, 0.0], [40.0, 0.0]]})  # another label, its image kept
    klane.io.write_label(paths["label"], moved, overwrite=True)
    counted = klane.labels.count_label_image(klane.io.read_bev_image_label(paths["bev_image_label"]))
    differ = int((counted != moved).sum())
    assert differ > 0 and (counted == label).all()
    monkeypatch.chdir(tree.parent)
    assert main(["check", "KLane", "--no-progress"]) == 1
    out = capsys.readouterr().out
    assert f"{TS[FRAME]}  bev_image_label: " in out and f"{differ} of the label's 21600 cells" in out


SAVING_LOOP = """
import pickle, sys
from pathlib import Path
from klane.app import saving
root, args_file, marker = Path(sys.argv[1]), sys.argv[2], Path(sys.argv[3])
with open(args_file, "rb") as f:
    both = pickle.load(f)
marker.write_text("saving")
n = 0
while True:
    paths, label, image, vertices = both[n % 2]
    with saving.TreeWriteLock(root):
        saving.save_label_files(paths, label, image, vertices, root=root)
    n += 1
"""


@pytest.mark.slow  # ~5 s: eight processes, each killed at a random moment
def test_a_process_saving_in_a_loop_killed_at_random_moments_leaves_all_old_or_all_new(old_and_new, tmp_path):
    """Real kills at moments nobody chose (tests.processes.kill_when): a process saving the frame's two versions
    in turn, SIGKILLed after a random delay; after each restart the three files are one version or the other."""
    import pickle
    import random
    import time

    from tests.processes import kill_when

    root, old, new, args_new = old_and_new
    args_old = _arguments(root)
    args_file = tmp_path / "args.pickle"
    args_file.write_bytes(pickle.dumps([args_new, args_old]))
    rng = random.Random(0)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path))
    for k in range(8):
        marker = tmp_path / f"saving-{k}"
        delay = rng.uniform(0.05, 0.6)
        began: list[float] = []

        def ready(marker=marker, delay=delay, began=began):
            if not marker.exists():
                return False
            began.append(began[0] if began else time.monotonic())
            return time.monotonic() - began[0] > delay

        kill_when(
            [sys.executable, "-c", SAVING_LOOP, str(root), str(args_file), str(marker)], ready, env=env, timeout_s=60
        )
        _restart(root)
        state = _all_old_or_all_new(root, old, new)
        assert state in ("old", "new"), (k, delay, state)
        assert _leftovers(root) == [], (k, _leftovers(root))


def _kill_after_the_journal(root: Path, old: tuple, args: tuple) -> None:
    calls = _killed_save(root, args, at=None)
    journal = next(i for i, call in enumerate(calls) if call.startswith("os.link ..klane-journal."))
    for path, data in zip(_files(root), old):
        path.write_bytes(data)
    assert _killed_save(root, args, at=journal + 3) == -signal.SIGKILL  # the journal in place, its temp removed
    assert list(root.glob(".klane-journal.*.json")) and _read(_files(root)) == old


def test_a_torn_save_whose_new_file_is_gone_is_rolled_back(old_and_new):
    root, old, _, args = old_and_new
    _kill_after_the_journal(root, old, args)
    temp = _new_temp(root, _files(root)[1])
    temp.unlink()
    temp.write_bytes(b"not what the journal says")  # the new label image
    found = _restart_report(root)
    assert [r.action for r in found] == ["rolled back"]
    assert _read(_files(root)) == old and _leftovers(root) == []


def test_a_torn_save_whose_files_changed_since_is_left_with_its_kept_versions_and_reported(old_and_new, capsys):
    """Neither finish nor roll back fits (the label was replaced by hand since): nothing is touched, the kept old
    versions stay (the start's temp removal spares them), and klane check says so."""
    from klane.io.check import check_tree

    root, old, _, args = old_and_new
    _kill_after_the_journal(root, old, args)
    _new_temp(root, _files(root)[1]).unlink()  # the new label image gone: no roll forward
    edited = root / "edited.pickle"
    edited.write_bytes(_files(root)[0].read_bytes() + b"edited")
    os.replace(edited, _files(root)[0])  # the label replaced since: no clean roll back either
    kept = _leftovers(root)
    found = _restart_report(root)
    assert [r.action for r in found] == ["left"]
    assert _leftovers(root) == kept  # the journal, the kept old versions and the other new files
    problems = check_tree(root, depth="quick").tree_problems
    assert any(
        "a save cut short (0 of 3 file(s) renamed in" in p and "compare the files by hand" in p for p in problems
    ), problems


def _new_temp(root: Path, target: Path) -> Path:
    """The temp holding the new version of ``target`` that the journal of the torn save names."""
    import json

    journal = json.loads(next(root.glob(".klane-journal.*.json")).read_text())
    return target.with_name(next(f["temp"] for f in journal["files"] if f["target"].endswith(target.name)))


def _restart_report(root: Path) -> list:
    from klane.app.saving import start_up

    return start_up(root)


@pytest.mark.parametrize("text", ["[" * 60000, '{"format": "klane-journal-1", "files": [{"target": "a\\nb"}]}', "\0"])
def test_a_hostile_journal_is_reported_and_saves_still_work(old_and_new, text):
    """A journal a tree ships (deep nesting, a name with a newline, bytes): not acted on, no crash, one line."""
    from klane.io.check import check_tree

    root, _, new, args = old_and_new
    (root / ".klane-journal.0a1b2c3d.json").write_text(text)
    found = _restart_report(root)
    assert [r.action for r in found] == ["left"] and "not acted on" in found[0].reason
    assert _killed_save(root, args, at=None)  # the next save goes through
    assert _read(_files(root)) == new
    problems = [p for p in check_tree(root, depth="quick").tree_problems if "klane-journal" in p]
    assert len(problems) == 1 and "\n" not in problems[0], problems


def test_a_save_stuck_in_another_thread_gives_503_after_the_wait(tree, monkeypatch):
    """The thread side of the tree lock has the same wait as the flock side: a save stuck holding it (a FIFO, a
    hung disk) makes the next save answer 503 rather than wait forever."""
    import threading

    from klane.app import saving

    monkeypatch.setattr(saving, "LOCK_WAIT_S", 0.3)
    lock = saving.TreeWriteLock(tree)
    lock.__enter__()  # a save of this app that never ends
    answers = []
    try:

        def again():
            try:
                with lock:
                    answers.append("entered")
            except saving.AppError as exc:
                answers.append(exc.status)

        thread = threading.Thread(target=again)
        thread.start()
        thread.join(timeout=10)
        assert answers == [503]
    finally:
        lock.__exit__(None, None, None)


@pytest.mark.slow  # ~3 s
def test_a_first_label_save_killed_at_every_call_leaves_no_label_or_the_whole_new_one(tree):
    """A frame's first label: the label and its image are created (never replacing a file another writer made
    meanwhile), the vertices too; after any kill and a restart the frame has none of the three or all of them."""
    key = "unlabelled"
    client = client_for(tree)
    _save(client, key, 1.5)
    new = _read(_files(tree, key))
    args = (klane.io.frame_paths(tree, SEQ[key], TS[key], "train"), *_arguments(tree, key)[1:])
    for path in _files(tree, key):
        path.unlink()
    none = (None, None, None)
    calls = len(_killed_save(tree, args, at=None))
    assert _read(_files(tree, key)) == new
    outcomes = set()
    for at in range(1, calls + 1):
        for path in _files(tree, key):
            path.unlink(missing_ok=True)
        assert _killed_save(tree, args, at=at) == -signal.SIGKILL, f"call {at} of {calls} was not reached"
        _restart(tree)
        now = _read(_files(tree, key))
        assert now in (none, new), (at, [n is None for n in now])
        assert _leftovers(tree) == [], (at, _leftovers(tree))
        outcomes.add(now == new)
    assert outcomes == {False, True}
