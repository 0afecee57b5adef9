"""Train TinyVLA by behaviour cloning on a demonstration store (`vlascope demos`).

Next-token cross-entropy on the 7 action tokens of every step of every successful
demonstration (the prompt and the image tokens are context), with OpenVLA's inference
preprocessing and its fine-tuning augmentation (a random crop of 90 % of the area; the
center crop at validation). Action statistics (q01/q99 per dimension, the gripper left
unnormalised) come from the training demonstrations and are stored in the checkpoint as
`norm_stats`. The demonstrations from --val-init-states are held out: their action-token
accuracy is logged every epoch.

Seeded and deterministic on the CPU. The run is resumable: its state is written every
--save-every steps to CHECKPOINT.resume.pt (beside the checkpoint, not inside it); the same
command continues from it. The checkpoint directory holds safetensors weights, the config
with `norm_stats`, the processor files and `training.json` (demonstrations, steps, seeds,
losses, wall time, the command); `vlascope demo --agent openvla --checkpoint CHECKPOINT`
and `vlascope collect --agent openvla --checkpoint CHECKPOINT` run it.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from vlascope_gym.commands.options import bounded_int, count, parse_init_states, positive_int

__all__ = ["add_arguments", "run"]


def _positive_float(text: str) -> float:
    import math

    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value) or value <= 0:
        raise argparse.ArgumentTypeError(f"expected a positive finite number, got {text!r}")
    return value


# (flag, BCConfig field, type, help): the training options, defaults read from BCConfig.
_CONFIG_FLAGS = (
    ("--epochs", "epochs", positive_int, "passes over the training steps"),
    ("--batch-size", "batch_size", positive_int, "examples per step"),
    ("--lr", "lr", _positive_float, "peak learning rate (AdamW, cosine decay)"),
    ("--hidden-size", "hidden_size", positive_int, "LLM width"),
    ("--layers", "num_layers", positive_int, "LLM decoder layers"),
    ("--heads", "num_heads", positive_int, "attention heads"),
    ("--vision-dim", "vision_dim", positive_int, "patch features"),
    ("--patch-size", "patch_size", positive_int, "patch side on the 224 px image (28: 64 tokens)"),
    ("--seed", "seed", count, "weights, order and crops"),
    ("--save-every", "save_every", positive_int, "steps between resumable states"),
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from vlascope_gym.training.config import BCConfig

    parser.add_argument("demos", type=Path, help="demonstration store (`vlascope demos --out`)")
    parser.add_argument("--out", type=Path, required=True, help="checkpoint directory to write")
    for flag, name, kind, text in _CONFIG_FLAGS:
        parser.add_argument(flag, dest=name, type=kind, default=getattr(BCConfig, name), help=text)
    parser.add_argument(
        "--val-init-states",
        type=parse_init_states,
        default=",".join(map(str, BCConfig.val_init_states)),
        help="initial states held out for validation",
    )
    parser.add_argument(
        "--featurizer",
        choices=("patch", "conv"),
        default=BCConfig.featurizer,
        help="each image token from a linear embedding of its patch (patch) or from a "
        "small convolutional stem first (conv; --patch-size a multiple of 4)",
    )
    parser.add_argument(
        "--drop-noops",
        action="store_true",
        help="leave out the no-op steps (still hand, unchanged gripper: the oracle's waits "
        "while its fingers move), as OpenVLA does with its LIBERO data; kept by default, "
        "since they teach the policy to wait for the fingers",
    )
    parser.add_argument(
        "--dtype",
        choices=("float32", "bfloat16"),
        default=BCConfig.dtype,
        help="the saved weights' dtype (bfloat16 halves the checkpoint)",
    )
    parser.add_argument(
        "--threads", type=bounded_int(1, 256, "--threads"), default=None, help="torch threads"
    )
    parser.add_argument(
        "--max-steps", type=count, default=None, help="stop after this many steps (smoke tests)"
    )
    parser.add_argument(
        "--limit", type=count, default=None, help="read at most this many demonstrations"
    )
    parser.add_argument("--restart", action="store_true", help="ignore a resumable state")


def run(args: argparse.Namespace) -> int:
    import torch

    from vlascope_gym.agents.tinyvla.tokenizer import build_tokenizer
    from vlascope_gym.commands import UsageError
    from vlascope_gym.training import BCConfig, load_demo_set, train_bc

    if not (args.demos / "dataset.json").is_file():
        raise UsageError(
            f"{args.demos} is not a rollout store (no dataset.json); make one with "
            "`vlascope demos --out DIR`"
        )
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    try:
        options = {name: getattr(args, name) for _, name, _, _ in _CONFIG_FLAGS}
        config = BCConfig(
            **options,
            featurizer=args.featurizer,
            val_init_states=tuple(args.val_init_states),
            dtype=args.dtype,
        ).validate()
        demos = load_demo_set(
            args.demos,
            build_tokenizer(),
            limit=args.limit,
            threads=torch.get_num_threads(),
            drop_noops=args.drop_noops,
        )
    except ValueError as err:
        print(f"vlascope bc: {err}")
        return 2
    print(
        f"{len(demos.rollout_ids)} demonstrations ({len(demos)} steps, {demos.noops_dropped} "
        f"no-op steps left out; {len(demos.dropped)} failed ones dropped); validation on "
        f"initial states {list(config.val_init_states)}"
    )
    try:
        result = train_bc(
            demos,
            args.out,
            config,
            source=str(args.demos.resolve()),
            resume=not args.restart,
            max_steps=args.max_steps,
        )
    except ValueError as err:
        print(f"vlascope bc: {err}")
        return 2
    last = result.record["history"][-1] if result.record["history"] else {}
    print(
        f"checkpoint: {result.checkpoint.resolve()} ({result.record['optimizer_steps']} steps, "
        f"{result.record['wall_time_s']:.0f} s; last: {last})"
    )
    return 0
