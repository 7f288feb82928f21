"""Tests of the ``ipm`` command-line dispatcher (diagrams.cli)."""

import subprocess
import sys
import types
from pathlib import Path

import pytest

from diagrams import cli

IPM = Path(sys.executable).parent / "ipm"


@pytest.fixture
def fake_command(monkeypatch):
    """Register a fake subcommand ``fake`` whose run() does what its --mode says."""
    module = types.ModuleType("ipm_fake_subcommand")
    calls = []

    def add_arguments(parser):
        parser.add_argument("--mode", choices=["ok", "value", "os", "runtime", "none"])
        parser.add_argument("--count", type=int, default=1)

    def run(args):
        calls.append(args)
        if args.mode == "value":
            raise ValueError("count: got -1,\nexpected a positive number")
        if args.mode == "os":
            raise FileNotFoundError(2, "No such file or directory", "/no/such/scene.yaml")
        if args.mode == "runtime":
            raise RuntimeError("a bug")
        if args.mode == "none":
            return None
        return 3 if args.count == 3 else 0

    module.add_arguments = add_arguments
    module.run = run
    monkeypatch.setitem(sys.modules, module.__name__, module)
    monkeypatch.setattr(cli, "SUBCOMMANDS", {"fake": (module.__name__, "a fake command")})
    return calls


def test_runs_the_subcommand_with_its_arguments(fake_command, capsys):
    assert cli.main(["fake", "--mode", "ok", "--count", "3"]) == 3
    assert fake_command[-1].count == 3 and fake_command[-1].command == "fake"
    assert cli.main(["fake", "--mode", "none"]) == 0
    assert capsys.readouterr().err == ""


@pytest.mark.parametrize(
    "mode, message",
    [
        ("value", "count: got -1, expected a positive number"),
        ("os", "[Errno 2] No such file or directory: '/no/such/scene.yaml'"),
    ],
)
def test_value_and_os_errors_print_one_line_and_exit_2(fake_command, capsys, mode, message):
    assert cli.main(["fake", "--mode", mode]) == 2
    captured = capsys.readouterr()
    assert captured.err == f"ipm fake: error: {message}\n"
    assert "Traceback" not in captured.err and captured.out == ""


def test_other_errors_are_not_hidden(fake_command):
    with pytest.raises(RuntimeError, match="a bug"):
        cli.main(["fake", "--mode", "runtime"])


def test_usage_errors_exit_2(fake_command, capsys):
    assert cli.main(["fake", "--count", "many"]) == 2
    assert "invalid int value" in capsys.readouterr().err
    assert cli.main(["nonesuch"]) == 2
    assert "invalid choice" in capsys.readouterr().err
    assert cli.main([]) == 2
    assert fake_command == []  # run() was never called


def test_help_lists_commands_without_importing_them(fake_command, monkeypatch, capsys):
    monkeypatch.setattr(
        cli, "SUBCOMMANDS", {**cli.SUBCOMMANDS, "broken": ("ipm_no_such_module", "broken one")}
    )
    assert cli.main(["--help"]) == 0
    out = capsys.readouterr().out
    assert "fake" in out and "a fake command" in out and "broken one" in out
    # Asking for the broken command itself reports the import failure on one line.
    assert cli.main(["broken", "--help"]) == 2
    err = capsys.readouterr().err
    assert (
        err.startswith("ipm broken: error: cannot import ipm_no_such_module")
        and err.count("\n") == 1
    )


def test_subcommand_help(fake_command, capsys):
    assert cli.main(["fake", "--help"]) == 0
    assert "--mode" in capsys.readouterr().out


def test_ipm_console_script_help():
    assert IPM.is_file(), f"{IPM} is not installed (pip install -e .)"
    result = subprocess.run(
        [str(IPM), "--help"], capture_output=True, text=True, timeout=60, check=False
    )
    assert result.returncode == 0, result.stderr
    assert "interactive perception and manipulation" in result.stdout
    assert "demo" in result.stdout
    assert result.stderr == ""
