"""The ``vlascope`` command.

Each subcommand lives in its own module, which defines ``add_arguments(parser)`` and
``run(args) -> int``; this file only wires them up, importing a module when its
subcommand runs so that ``vlascope --help`` stays fast.
"""

from __future__ import annotations

import argparse
import importlib
import sys


class UsageError(Exception):
    """A command's arguments are wrong in a way their parsers cannot see alone (e.g. one
    option needs another): reported like argparse's own errors, exit status 2."""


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
    "demo": ("vlascope_gym.demo", "run monitored episodes on the built-in scene (the main job)"),
    "gallery": ("vlascope_gym.perturb.gallery", "draw every shift type at every level (PNG)"),
    "train": ("vlascope_gym.train", "fit the method on a rollout store, export the ONNX bundle"),
    "evaluate": ("vlascope_gym.evaluate", "the paper's evaluation of a store: tables and plots"),
    "collect": ("vlascope_gym.collect", "run the shift protocol, record every rollout"),
    "bench": ("vlascope_gym.bench", "list or run the speed benchmarks of a source checkout"),
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="vlascope",
        description="Shift-aware failure prediction for vision-language-action policies.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module_name, help_text) in COMMANDS.items():
        module = importlib.import_module(module_name)
        p = sub.add_parser(
            name, help=help_text, description=module.__doc__, formatter_class=HelpFormatter
        )
        module.add_arguments(p)
        p.set_defaults(_run=module.run, _parser=p)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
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
