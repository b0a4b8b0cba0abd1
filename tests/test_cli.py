"""The CLI's contract: --help, --version, one-line errors with exit code 2."""

import subprocess
import sys

from labctl import __version__
from labctl.cli import main


def test_version(capsys):
    try:
        main(["--version"])
    except SystemExit as exc:
        assert exc.code == 0
    assert __version__ in capsys.readouterr().out


def test_help_lists_subcommands(capsys):
    try:
        main(["--help"])
    except SystemExit as exc:
        assert exc.code == 0
    out = capsys.readouterr().out
    from labctl.cli import _subcommand_modules

    assert "usage: labctl" in out
    assert all(m.__name__.rsplit(".", 1)[1] in out for m in _subcommand_modules())


def test_unknown_subcommand_is_one_line_exit_2(capsys):
    assert main(["no-such-command"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("labctl: error:")


def test_console_entry_point_runs_as_module():
    res = subprocess.run([sys.executable, "-m", "labctl", "--version"], capture_output=True, text=True)
    assert res.returncode == 0 and __version__ in res.stdout
