"""Run one of the speed benchmarks of a source checkout (``benchmarks/*.py``).

Each benchmark measures against a baseline in the same run and prints medians of several
runs as a table; see the README's Speed section for the figures of the reference machine.
Without a NAME, lists them with their one-line descriptions. Arguments after NAME go to
the script (``vlascope bench env_speed -- --repeats 3``).

The scripts live in the repository, not in the installed package: this needs an editable
install from a clone (``pip install -e .``).

Example:
    vlascope bench
    vlascope bench scoring_latency -- --repeats 3
"""

from __future__ import annotations

import argparse
import ast
import subprocess
import sys
from pathlib import Path

__all__ = ["add_arguments", "benchmarks_dir", "list_benchmarks", "run"]


def benchmarks_dir() -> Path | None:
    """The checkout's ``benchmarks/`` folder, or None for a non-editable install."""
    folder = Path(__file__).resolve().parents[2] / "benchmarks"
    return folder if folder.is_dir() else None


def list_benchmarks(folder: Path) -> dict[str, str]:
    """Benchmark name -> the first line of its docstring."""
    found = {}
    for path in sorted(folder.glob("*.py")):
        doc = ast.get_docstring(ast.parse(path.read_text())) or ""
        found[path.stem] = doc.strip().splitlines()[0] if doc.strip() else ""
    return found


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("name", nargs="?", help="benchmark to run (omit to list them)")
    parser.add_argument("script_args", nargs=argparse.REMAINDER, help="arguments for it")


def run(args: argparse.Namespace) -> int:
    folder = benchmarks_dir()
    if folder is None:
        print(
            "vlascope bench: no benchmarks/ folder beside the package; the benchmarks ship "
            "with the source: clone the repository and `pip install -e .` there"
        )
        return 2
    found = list_benchmarks(folder)
    if args.name is None:
        width = max(map(len, found))
        for name, line in found.items():
            print(f"{name:<{width}}  {line}")
        return 0
    if args.name not in found:
        print(
            f"vlascope bench: unknown benchmark {args.name!r}; expected one of: {', '.join(found)}"
        )
        return 2
    script_args = args.script_args[1:] if args.script_args[:1] == ["--"] else args.script_args
    return subprocess.call([sys.executable, str(folder / f"{args.name}.py"), *script_args])
