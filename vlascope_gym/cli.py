"""The ``vlascope`` command.

Each subcommand lives in its own module, which defines ``add_arguments(parser)`` and
``run(args) -> int``; this file only wires them up, importing a module when its
subcommand runs so that ``vlascope --help`` stays fast.
"""

from __future__ import annotations

import argparse
import importlib
import sys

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
        p = sub.add_parser(name, help=help_text, description=module.__doc__)
        module.add_arguments(p)
        p.set_defaults(_run=module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    return int(args._run(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
