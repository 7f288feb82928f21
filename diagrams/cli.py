"""ipm: interactive perception and manipulation of articulated objects, simulated in Drake.

A simulated 7-DOF arm pushes unknown articulated objects on a table while an RGB-D camera
watches; from the motion alone ipm finds the rigid bodies and joints and writes a
MultibodyPlant model (SDFormat) of each object. Run ``ipm COMMAND --help`` for a command's
options.
"""

import argparse
import importlib
import sys
from collections.abc import Sequence

__all__ = ["SUBCOMMANDS", "build_parser", "main"]

#: Subcommand name -> (module, one-line help). Each module exposes
#: ``add_arguments(parser: argparse.ArgumentParser) -> None`` and
#: ``run(args: argparse.Namespace) -> int``; it is imported only when its command runs
#: (or its ``--help`` is asked for).
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("diagrams.demo", "push an object in the simulated station and watch it"),
    "explore": ("diagrams.explore", "push an unknown object until its kinematic model is found"),
    "analyze": ("diagrams.analyze", "find bodies and joints in recorded feature tracks or a video"),
    "learn": ("diagrams.learn", "learning curves of the relational planner vs random"),
    "bench": ("diagrams.bench", "batch evaluation: explore catalog objects, summary tables"),
    "manipulate": (
        "diagrams.manipulate",
        "push a discovered object to a target joint configuration",
    ),
}


class _CommandImportError(Exception):
    """A subcommand's module could not be imported or lacks its entry points."""


def _load(name: str):
    module_name, _ = SUBCOMMANDS[name]
    try:
        module = importlib.import_module(module_name)
    except ImportError as e:
        raise _CommandImportError(f"cannot import {module_name}: {e}") from e
    for attr in ("add_arguments", "run"):
        if not callable(getattr(module, attr, None)):
            raise _CommandImportError(f"module {module_name} has no function {attr}(...)")
    return module


def _first_command(argv: Sequence[str]) -> str | None:
    """The first argument that names a subcommand (options before it are top-level)."""
    for arg in argv:
        if arg == "--":
            return None
        if not arg.startswith("-"):
            return arg if arg in SUBCOMMANDS else None
    return None


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """Build the ``ipm`` argument parser.

    Args:
        command: the subcommand whose module is imported and asked for its arguments (the
            others are listed with their help only, so that ``ipm --help`` imports nothing).

    Returns:
        The parser; a parsed namespace carries ``command`` (the subcommand name).

    Raises:
        _CommandImportError: ``command``'s module cannot be imported.
    """
    parser = argparse.ArgumentParser(
        prog="ipm", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, (_, help_text) in SUBCOMMANDS.items():
        sub = subparsers.add_parser(name, help=help_text, description=help_text)
        if name == command:
            module = _load(name)
            module.add_arguments(sub)
            sub.set_defaults(_run=module.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the ``ipm`` command line.

    Args:
        argv: the arguments after the program name; None reads ``sys.argv[1:]``.

    Returns:
        The exit status: the subcommand's return value; 2 after a usage error, or when the
        subcommand raised ``ValueError`` or ``OSError`` (reported as one line
        ``ipm <command>: error: <message>`` on stderr, without a traceback); 0 after ``--help``.
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    command = _first_command(argv)
    try:
        parser = build_parser(command)
    except _CommandImportError as e:
        print(f"ipm {command}: error: {_one_line(e)}", file=sys.stderr)
        return 2
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:  # --help, or a usage error argparse already reported
        return e.code if isinstance(e.code, int) else 2
    try:
        status = args._run(args)
    except (ValueError, OSError) as e:
        print(f"ipm {args.command}: error: {_one_line(e)}", file=sys.stderr)
        return 2
    if status is None:
        return 0
    if not isinstance(status, int) or isinstance(status, bool):
        print(
            f"ipm {args.command}: error: the command returned {status!r}, not an exit status",
            file=sys.stderr,
        )
        return 2
    return status


def _one_line(error: BaseException) -> str:
    text = " ".join(str(error).split())
    return text or type(error).__name__


if __name__ == "__main__":
    sys.exit(main())
