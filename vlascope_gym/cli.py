"""The ``vlascope`` command.

Each subcommand lives in its own module of :mod:`vlascope_gym.commands`, which defines
``add_arguments(parser)`` and ``run(args) -> int``; this file only wires them up. The
modules import their heavy stacks (the simulator, torch, scikit-learn, h5py) inside
``run``, so building every parser (``vlascope --help``) loads none of them.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from vlascope_gym.commands import UsageError

__all__ = ["COMMANDS", "UsageError", "build_parser", "main"]


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Keeps the commands' docstrings as written and shows every option's default."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        default = action.default
        shown = not (default is None or default is False or default is argparse.SUPPRESS)
        shown = shown and not action.required
        if shown and "default" not in text and action.option_strings:
            text += " (default: %(default)s)"
        return text


# name -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": (
        "vlascope_gym.commands.demo",
        "run monitored episodes on the built-in scene (the main job)",
    ),
    "gallery": ("vlascope_gym.commands.gallery", "draw every shift type at every level (PNG)"),
    "train": (
        "vlascope_gym.commands.train",
        "fit the method on a rollout store, export the ONNX bundle",
    ),
    "evaluate": (
        "vlascope_gym.commands.evaluate",
        "the paper's evaluation of a store: tables and plots",
    ),
    "collect": ("vlascope_gym.commands.collect", "run the shift protocol, record every rollout"),
    "demos": (
        "vlascope_gym.commands.demos",
        "record the oracle's demonstrations (frames included) for behaviour cloning",
    ),
    "bc": ("vlascope_gym.commands.bc", "train TinyVLA by behaviour cloning on demonstrations"),
    "bench": (
        "vlascope_gym.commands.bench",
        "list or run the speed benchmarks of a source checkout",
    ),
}


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The ``vlascope`` parser; with ``only``, just that subcommand's module is imported
    and its options added (the others are listed by name and help line)."""
    parser = argparse.ArgumentParser(
        prog="vlascope",
        description="Shift-aware failure prediction for vision-language-action policies.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module_name, help_text) in COMMANDS.items():
        if only is not None and name != only:
            sub.add_parser(name, help=help_text)
            continue
        module = importlib.import_module(module_name)
        p = sub.add_parser(
            name, help=help_text, description=module.__doc__, formatter_class=HelpFormatter
        )
        module.add_arguments(p)
        p.set_defaults(_run=module.run, _parser=p)
    return parser


def _command_in(argv: list[str]) -> str:
    """The subcommand ``argv`` names ("" for none: ``vlascope --help``)."""
    for word in argv:
        if not word.startswith("-"):
            return word if word in COMMANDS else ""
    return ""


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser(only=_command_in(argv))
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    try:
        return int(args._run(args) or 0)
    except UsageError as err:
        args._parser.error(str(err))  # prints usage and "vlascope CMD: error: ...", exits 2


if __name__ == "__main__":
    sys.exit(main())
