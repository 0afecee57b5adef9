"""Cost of OpenVLAAgent's captures over a plain ``predict_action``-style generation.

Every round times, in a seeded random order, on the same prepared inputs (one synthetic
256 px render through OpenVLA's preprocessing and prompt):

- ``plain``: ``model.generate(**inputs, max_new_tokens=7, do_sample=False)``, what
  OpenVLA's ``predict_action`` runs (the baseline);
- ``hooks``: the agent's generation with its forward hooks, ``representation`` only (every
  step of a rollout);
- ``hooks+initial``: the same plus the ``initial`` capture (the first step after reset);
- ``hidden_states``: the alternative, ``generate(output_hidden_states=True,
  return_dict_in_generate=True)``, both captures read from the prefill's returned states.

Each variant's median over ``--repeats`` rounds (after warm-up) is reported with its ratio to
``plain``'s median and the median of the per-round paired ratios; the target is under 2 %
overhead for the agent's choice. On CUDA every call is synchronised. Both capture methods are
checked to return the same vectors before timing.

    python benchmarks/capture_overhead.py [--hidden-size 64] [--layers 2] [--repeats 40]
        [--device cuda] [--dtype bfloat16] [--checkpoint DIR --trust-remote-code] [--json F]
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from collections.abc import Callable

import numpy as np
import torch
from tqdm import tqdm

from vlascope_gym.agents import OpenVLAAgent, TinyVLA, openvla

TARGET_OVERHEAD = 0.02
INSTRUCTION = "pick up the black bowl between the plate and the ramekin and place it on the plate"


def hidden_state_captures(agent: OpenVLAAgent, inputs: dict) -> tuple[np.ndarray, np.ndarray]:
    """The ``output_hidden_states`` alternative: both captures from generate's returned states."""
    out = agent.model.generate(
        **inputs,
        max_new_tokens=agent.action_dim,
        do_sample=False,
        num_beams=1,
        output_hidden_states=True,
        return_dict_in_generate=True,
    )
    prefill = out.hidden_states[0]  # (embeddings, layer 1, ..., final-norm output)
    embeds = prefill[0][0].float()
    n_patches = embeds.shape[0] - inputs["input_ids"].shape[1]
    initial = torch.cat([embeds[1 : 1 + n_patches].mean(0), embeds[1 + n_patches :].mean(0)])
    return initial.cpu().numpy(), prefill[-1][0, -1].float().cpu().numpy()


class _TimedCapture(openvla._PrefillCapture):
    """The agent's capture with its own work (install, hook bodies, removal) timed."""

    spent = 0.0

    def _timed(self, fn: Callable[[], object]) -> object:
        start = time.perf_counter()
        try:
            return fn()
        finally:
            _TimedCapture.spent += time.perf_counter() - start

    def _on_llm_inputs(self, *args: object) -> None:
        self._timed(lambda: super(_TimedCapture, self)._on_llm_inputs(*args))

    def _on_final_norm(self, *args: object) -> None:
        self._timed(lambda: super(_TimedCapture, self)._on_final_norm(*args))

    def __enter__(self) -> _TimedCapture:
        self._timed(super().__enter__)
        return self

    def __exit__(self, *exc: object) -> None:
        self._timed(lambda: super(_TimedCapture, self).__exit__(*exc))


def direct_hook_cost(agent: OpenVLAAgent, inputs: dict, capture_initial: bool, n: int) -> float:
    """Median seconds per generation spent in the capture's own code (end-to-end ratios on a
    busy CPU are noisier than the effect; this bounds it from below, without dispatch)."""
    original = openvla._PrefillCapture
    openvla._PrefillCapture = _TimedCapture
    try:
        costs = []
        for _ in range(n):
            _TimedCapture.spent = 0.0
            agent.generate(inputs, capture_initial=capture_initial)
            costs.append(_TimedCapture.spent)
    finally:
        openvla._PrefillCapture = original
    return statistics.median(costs)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--checkpoint", help="an OpenVLA checkpoint directory (default TinyVLA)")
    parser.add_argument("--trust-remote-code", action="store_true")
    parser.add_argument("--hidden-size", type=int, default=64, help="TinyVLA width")
    parser.add_argument("--layers", type=int, default=2, help="TinyVLA decoder layers")
    parser.add_argument("--repeats", type=int, default=40)
    parser.add_argument("--warmup", type=int, default=5)
    parser.add_argument("--device", default=None, help="default: cuda if available")
    parser.add_argument("--dtype", default=None, choices=["bfloat16", "float32"])
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", help="write the results here")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)

    dtype = getattr(torch, args.dtype) if args.dtype else None
    if args.checkpoint:
        agent = OpenVLAAgent.from_pretrained(
            args.checkpoint,
            device=args.device,
            dtype=dtype,
            trust_remote_code=args.trust_remote_code,
        )
        model_name = args.checkpoint
    else:
        tiny = TinyVLA(seed=args.seed, hidden_size=args.hidden_size, num_layers=args.layers)
        path = tiny.save_pretrained(tempfile.mkdtemp(prefix="tinyvla-"))
        agent = OpenVLAAgent.from_pretrained(path, device=args.device, dtype=dtype)
        model_name = f"TinyVLA(hidden_size={args.hidden_size}, num_layers={args.layers})"
    device = agent.device
    render = np.random.default_rng(args.seed).integers(0, 256, (256, 256, 3), dtype=np.uint8)
    inputs = agent.prepare_inputs({"agentview_image": render, "instruction": INSTRUCTION})

    def sync() -> None:
        if device.type == "cuda":
            torch.cuda.synchronize(device)

    with torch.inference_mode():
        hooked = agent.generate(inputs, capture_initial=True)
        initial, representation = hidden_state_captures(agent, inputs)
    tol = 1e-2 if agent.dtype == torch.bfloat16 else 1e-5
    np.testing.assert_allclose(hooked.initial, initial, rtol=tol, atol=tol)
    np.testing.assert_allclose(hooked.representation, representation, rtol=tol, atol=tol)

    @torch.inference_mode()
    def plain() -> None:
        agent.model.generate(
            **inputs, max_new_tokens=agent.action_dim, do_sample=False, num_beams=1
        )

    variants: dict[str, Callable[[], object]] = {
        "plain": plain,
        "hooks": lambda: agent.generate(inputs, capture_initial=False),
        "hooks+initial": lambda: agent.generate(inputs, capture_initial=True),
        "hidden_states": torch.inference_mode()(lambda: hidden_state_captures(agent, inputs)),
    }
    rng = np.random.default_rng(args.seed)
    times: dict[str, list[float]] = {name: [] for name in variants}
    for round_ in tqdm(range(args.warmup + args.repeats), desc="rounds"):
        for name in rng.permutation(list(variants)):
            sync()
            start = time.perf_counter()
            variants[name]()
            sync()
            if round_ >= args.warmup:
                times[name].append(time.perf_counter() - start)

    base = statistics.median(times["plain"])
    results = {
        "model": model_name,
        "device": str(device),
        "dtype": str(agent.dtype).removeprefix("torch."),
        "attn_implementation": agent.model.config._attn_implementation,
        "torch_threads": torch.get_num_threads(),
        "repeats": args.repeats,
        "variants": {},
    }
    print(f"\n{model_name} on {device} ({results['dtype']}), {args.repeats} rounds")
    print(f"{'variant':<15} {'median ms':>10} {'ratio':>8} {'paired ratio':>13} {'IQR':>17}")
    for name, values in times.items():
        median = statistics.median(values)
        ratios = [v / b for v, b in zip(values, times["plain"], strict=True)]
        q1, paired, q3 = statistics.quantiles(ratios, n=4)
        results["variants"][name] = {
            "median_ms": 1e3 * median,
            "ratio": median / base,
            "paired_ratio": paired,
            "paired_ratio_iqr": [q1, q3],
        }
        print(
            f"{name:<15} {1e3 * median:>10.3f} {median / base:>8.4f} {paired:>13.4f} "
            f"[{q1:.4f}, {q3:.4f}]"
        )
    for capture_initial, key in ((False, "hooks"), (True, "hooks+initial")):
        cost = direct_hook_cost(agent, inputs, capture_initial, args.repeats)
        results["variants"][key]["direct_cost_ms"] = 1e3 * cost
        results["variants"][key]["direct_cost_fraction"] = cost / base
        print(
            f"{key}: the capture's own code takes {1e6 * cost:.0f} us per generation, "
            f"{100 * cost / base:.3f} % of plain"
        )
    kept = results["variants"]["hooks"]["paired_ratio"] - 1
    first = results["variants"]["hooks+initial"]["paired_ratio"] - 1
    verdict = "meets" if max(kept, first) < TARGET_OVERHEAD else "misses"
    print(
        f"capture overhead (hooks, paired median): {100 * kept:+.2f} % per step, "
        f"{100 * first:+.2f} % on the first step after reset; {verdict} the "
        f"{100 * TARGET_OVERHEAD:.0f} % target"
    )
    q1, q3 = results["variants"]["hooks"]["paired_ratio_iqr"]
    if q3 - q1 > TARGET_OVERHEAD:
        print(
            f"note: the paired ratios' IQR ({q3 - q1:.3f}) is wider than the target; the timings "
            "are noisy (a busy machine?), so rely on the direct cost above or rerun"
        )
    results["verdict"] = verdict
    if args.json:
        with open(args.json, "w", encoding="utf-8") as f:
            json.dump(results, f, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
