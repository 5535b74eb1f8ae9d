import pytest

from klane.atomic import atomic_write_bytes, atomic_write_text


def test_atomic_write_and_refuse_overwrite(tmp_path):
    path = tmp_path / "sub" / "a.txt"
    atomic_write_text(path, "one")
    assert path.read_text() == "one"
    with pytest.raises(FileExistsError, match="already exists"):
        atomic_write_text(path, "two", overwrite=False)
    assert path.read_text() == "one"
    atomic_write_bytes(path, b"three")
    assert path.read_bytes() == b"three"
    assert [p.name for p in path.parent.iterdir()] == ["a.txt"]  # no temp files left


def test_atomic_write_uses_normal_file_mode(tmp_path):
    import os

    umask = os.umask(0)
    os.umask(umask)
    path = atomic_write_text(tmp_path / "b.txt", "x")
    assert path.stat().st_mode & 0o777 == 0o666 & ~umask


def test_remove_stale_temps_removes_only_plain_temp_files_of_the_names(tmp_path):
    from klane.atomic import remove_stale_temps

    stale = tmp_path / ".last.pt.ab12cd34.tmp"
    stale.write_bytes(b"half a checkpoint")
    kept = {
        ".best.pt.ab12cd34.tmp": "not one of the names",
        ".last.pt.tmp": "no random part",
        "last.pt": "the real file",
        ".last.pt.notes.tmp.txt": "another name",
    }
    for name, text in kept.items():
        (tmp_path / name).write_text(text)
    (tmp_path / ".last.pt.dir00000.tmp").mkdir()  # a folder named like a temp: not ours to delete
    (tmp_path / ".last.pt.link0000.tmp").symlink_to(tmp_path / "last.pt")
    assert remove_stale_temps(tmp_path, ["last.pt"]) == [stale]
    assert not stale.exists()
    assert all((tmp_path / name).read_text() == text for name, text in kept.items())
    assert (tmp_path / ".last.pt.dir00000.tmp").is_dir() and (tmp_path / ".last.pt.link0000.tmp").is_symlink()
    assert remove_stale_temps(tmp_path / "missing", ["last.pt"]) == []
