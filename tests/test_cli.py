import subprocess
import sys

import pytest

from klane.cli import build_parser, main


def test_help_lists_commands(capsys):
    assert main([]) == 0
    out = capsys.readouterr().out
    assert "usage: klane" in out


def test_every_subcommand_has_help_in_process(capsys):
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    for name in sub.choices:
        with pytest.raises(SystemExit) as exit_info:
            main([name, "--help"])
        assert exit_info.value.code == 0, name
        assert f"klane {name}" in capsys.readouterr().out, name


@pytest.mark.slow  # a fresh interpreter per subcommand (~13 s): the help of each also works as `python -m klane`
def test_every_subcommand_has_help():
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    for name in sub.choices:
        proc = subprocess.run(
            [sys.executable, "-m", "klane", name, "--help"], capture_output=True, text=True, check=False
        )
        assert proc.returncode == 0, (name, proc.stderr)
        assert f"klane {name}" in proc.stdout
