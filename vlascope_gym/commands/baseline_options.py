"""``vlascope evaluate``'s baseline flags: ``--baselines``, ``--baseline-seeds``,
``--baseline-epochs``, ``--no-baseline-latency``.

:func:`add_arguments` adds them and :func:`check_arguments` validates them before any work
starts (a bad name or a missing torch fails at once, with a clear message), giving the
:class:`~vlascope_gym.baselines.harness.BaselineOptions` the harness runs.
"""

from __future__ import annotations

import argparse

from vlascope_gym.baselines.registry import BASELINES, NEURAL_BASELINES, parse_baselines
from vlascope_gym.commands.options import int_at_least

__all__ = ["add_arguments", "check_arguments", "parse_epochs"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    g = parser.add_argument_group("baselines (the paper's Table risk_baselines)")
    g.add_argument(
        "--baselines",
        default=None,
        metavar="NAMES",
        help="comma-separated baselines to retrain on the same folds and compare: "
        f"{', '.join(BASELINES)}, or 'all' (default: none)",
    )
    g.add_argument(
        "--baseline-seeds",
        type=int,
        nargs="+",
        default=[0, 1, 2],
        metavar="SEED",
        help="seeds of the neural baselines; the table shows mean ± std (default 0 1 2)",
    )
    g.add_argument(
        "--baseline-epochs",
        type=parse_epochs,
        default=None,
        metavar="N|NAME=N,...",
        help="training epochs of the neural baselines: one N for all, or per baseline, "
        "e.g. actprobe=100,safe-mlp=50,safe-lstm=5 (unnamed ones keep their default). "
        "Default: their full budgets, ActProbe 400 with early stopping, SAFE 1000; on a "
        "CPU those take hours (see docs/benchmark), lower them for a quick comparison",
    )
    g.add_argument(
        "--no-baseline-latency",
        action="store_true",
        help="skip the latency columns (they are the only non-deterministic numbers)",
    )


def parse_epochs(text: str) -> int | dict[str, int]:
    """``--baseline-epochs``: ``"50"`` (all neural baselines) or ``"actprobe=100,safe-lstm=5"``."""

    def positive(value: str, what: str) -> int:
        return int_at_least(1, f"{what} must be a positive integer")(value)

    if "=" not in text:
        return positive(text.strip(), "epochs")
    out: dict[str, int] = {}
    for item in filter(None, (x.strip() for x in text.split(","))):
        name, sep, value = item.partition("=")
        name = name.strip()
        if not sep or name not in NEURAL_BASELINES:
            raise argparse.ArgumentTypeError(
                f"{item!r}: expected NAME=N with NAME one of {', '.join(NEURAL_BASELINES)}"
            )
        if name in out:
            raise argparse.ArgumentTypeError(f"{name} is given twice in {text!r}")
        out[name] = positive(value.strip(), f"epochs of {name}")
    return out


def check_arguments(args: argparse.Namespace):
    """The validated :class:`~vlascope_gym.baselines.harness.BaselineOptions`, or None
    without ``--baselines``; ValueError on bad ones."""
    from vlascope_gym.baselines.harness import BaselineOptions

    if not getattr(args, "baselines", None):
        return None
    specs = tuple(parse_baselines(args.baselines))
    seeds = tuple(args.baseline_seeds)
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"--baseline-seeds repeats a seed: {list(seeds)}")
    epochs = args.baseline_epochs
    if isinstance(epochs, str):  # set programmatically rather than through the parser
        epochs = parse_epochs(epochs)
    if isinstance(epochs, int) and epochs < 1:
        raise ValueError(f"--baseline-epochs must be >= 1, got {epochs}")
    if any(s.neural for s in specs):
        try:
            import vlascope_gym.baselines.neural  # noqa: F401
        except ImportError as err:
            raise ValueError(str(err)) from None
    n_jobs = getattr(args, "jobs", 1) or 1
    return BaselineOptions(specs, seeds, epochs, not args.no_baseline_latency, n_jobs)
