import subprocess
import sys

from klane.cli import build_parser, main


def test_help_lists_commands(capsys):
    assert main([]) == 0
    out = capsys.readouterr().out
    assert "usage: klane" in out


def test_every_subcommand_has_help():
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    for name in sub.choices:
        proc = subprocess.run([sys.executable, "-m", "klane", name, "--help"], capture_output=True, text=True, check=False)
        assert proc.returncode == 0, (name, proc.stderr)
        assert f"klane {name}" in proc.stdout
