"""Monitored episodes of the scripted agent on the built-in scene: the main job.

Needs nothing but the package: the built-in LIBERO-Spatial scene, the scripted agent (the
stand-in for OpenVLA) and the VLA-Scope bundle shipped in the package (trained by
scripts/build_builtin_bundle.sh on the built-in benchmark store, docs/benchmark/). It runs a
handful of episodes, in distribution and under several shift types, each under
RiskMonitorWrapper, and prints per episode the shift, the OOD score, the predicted type,
the gate, the failure risk after 10, 30 and 60 actions and at the end, the conformal
alarm and the outcome. The episodes come from the collection protocol with a seed other
than the one the bundle was trained on, so the bundle has not seen them. It writes the risk
curves (PNG), the first frame of each episode (PNG) and the table (Markdown and JSON) to
--out.
"""

from __future__ import annotations

import argparse
import json
import math
import textwrap
from pathlib import Path
from typing import Any

__all__ = ["add_arguments", "run", "run_episodes"]

DEFAULT_OUT = Path("vlascope_out") / "demo"
CAMERA_SIZE = 256  # the camera size the built-in bundle's rollouts were collected at
DEMO_SEED = 3  # the built-in bundle was trained on the protocol with seed 0
DEFAULT_TASKS = "2"
DEFAULT_TYPES = "camera,light,noise,layout"
CHECKPOINTS = (10, 30, 60)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from vlascope_gym import agents
    from vlascope_gym.commands.options import count, parse_tasks, parse_types, positive_int

    # HelpFormatter appends each default to its help line.
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="output folder")
    parser.add_argument("--tasks", type=parse_tasks, default=DEFAULT_TASKS, help="task ids")
    parser.add_argument(
        "--types", type=parse_types, default=DEFAULT_TYPES, help="shift types, one episode each"
    )
    parser.add_argument("--id-episodes", type=count, default=1, help="ID episodes per task")
    parser.add_argument("--seed", type=count, default=DEMO_SEED, help="protocol seed")
    parser.add_argument(
        "--camera-size",
        type=positive_int,
        default=CAMERA_SIZE,
        help="render size in px (the built-in bundle's rollouts were rendered at it)",
    )
    parser.add_argument("--max-steps", type=positive_int, default=220, help="action budget")
    parser.add_argument("--workers", type=positive_int, default=2, help="processes for episodes")
    parser.add_argument("--bundle", default="builtin", help="a bundle directory, or builtin")
    parser.add_argument(
        "--agent",
        choices=[n for n in agents.available() if not agents.registry.entry(n).required],
        default="scripted",
        help="the policy (the oracle needs a bundle trained on its rollouts)",
    )


def _agent_mismatch(recorded: Any, name: str, seed: int) -> list[str]:
    """How the demo's agent differs from the one the bundle records (empty: it matches)."""
    from vlascope_gym import agents
    from vlascope_gym.agents.base import identity_mismatch

    if not isinstance(recorded, dict):
        return []
    config = agents.registry.select_options(name, seed=seed)
    return identity_mismatch(recorded, agents.describe(name, **config))


class _EpisodeRunner:
    """Runs episode specs under RiskMonitorWrapper, keeping one scene env alive at a time."""

    def __init__(self, bundle: str, agent: str, camera_size: int, max_steps: int, seed: int):
        from vlascope_gym import agents, scoring
        from vlascope_gym.runs.episode import SceneCache

        self.scorer = scoring.load(bundle)
        self.alarm = "conformal" if "alarm" in self.scorer.manifest else None
        self.scenes = SceneCache(
            agent,
            agents.registry.select_options(agent, seed=seed),
            keep=1,
            camera_size=camera_size,
            max_steps=max_steps,
        )

    def __call__(self, spec) -> dict:
        from vlascope_gym.runs.episode import run_episode
        from vlascope_gym.wrappers import RiskMonitorWrapper

        env, policy = self.scenes.get(spec.task_id)
        risks: list[float] = []
        alarm_step: list[int] = []

        def monitor(shifted):
            return RiskMonitorWrapper(shifted, agent=policy, scorer=self.scorer, alarm=self.alarm)

        def on_step(_, info) -> None:
            risks.append(info["failure_risk"])
            if info["alarm"] and not alarm_step:
                alarm_step.append(info["risk_step"])

        end = run_episode(env, policy, spec, wrap=monitor, on_step=on_step)
        obs, info = end.reset_obs, end.info
        return {
            "task_id": spec.task_id,
            "shift": end.reset_info["shift"]["type"],
            "level": end.reset_info["shift"].get("level"),
            "instruction": obs["instruction"],
            "first_frame": obs["agentview_image"][::-1].copy(),  # upright
            "risks": risks,
            "alarm_step": alarm_step[0] if alarm_step else None,
            "ood_score": info["ood_score"],
            "ood_type": info["ood_type"],
            "ood_gate": info["ood_gate"],
            "success": bool(info["success"]),
            "T": info["risk_step"],
        }

    def close(self) -> None:
        self.scenes.close()


def run_episodes(
    specs,
    bundle: str,
    *,
    agent: str,
    camera_size: int,
    max_steps: int,
    seed: int,
    workers: int = 1,
    progress: bool = True,
) -> list[dict]:
    """Run each episode spec under RiskMonitorWrapper; one record per episode, in order.

    With ``workers > 1`` the episodes run in that many processes (each loads the bundle and
    builds its own scene); every episode depends only on its spec, so the records are the
    same whatever the worker count.
    """
    from tqdm.auto import tqdm

    config = (str(bundle), agent, camera_size, max_steps, seed)
    bar = tqdm(total=len(specs), desc="episodes", unit="episode", disable=not progress)
    records: list[dict | None] = [None] * len(specs)

    def done(i: int, record: dict) -> None:
        records[i] = record
        bar.update()

    if workers <= 1 or len(specs) <= 1:
        runner = _EpisodeRunner(*config)
        try:
            for i, spec in enumerate(specs):
                done(i, runner(spec))
        finally:
            runner.close()
    else:
        from vlascope_gym.runs.pool import run_in_processes

        run_in_processes(_EpisodeRunner, config, specs, min(workers, len(specs)), done)
    bar.close()
    return records


def saved_steps(record: dict) -> int:
    """Steps ``on_alarm="truncate"`` would not have simulated: the episode ends at its alarm."""
    return 0 if record["alarm_step"] is None else record["T"] - record["alarm_step"]


def truncation_summary(records: list[dict]) -> str:
    """What ending every alarmed episode at its alarm would have saved, and cost."""
    caught = [r for r in records if r["alarm_step"] is not None and not r["success"]]
    cut = [r for r in records if r["alarm_step"] is not None and r["success"]]
    failed = [r for r in records if not r["success"]]
    total = sum(r["T"] for r in records)
    saved = sum(saved_steps(r) for r in records)
    return (
        f"with on_alarm='truncate': {len(caught)} of {len(failed)} failing episodes end at "
        f"their alarm ({sum(saved_steps(r) for r in caught)} of "
        f"{sum(r['T'] for r in failed)} of their steps saved), {len(cut)} successful "
        f"episode(s) would be cut short; {saved} of {total} steps in all "
        f"({saved / total:.0%})"
        if total
        else "no steps"
    )


def _risk_at(record: dict, k: int) -> float | None:
    """The risk after ``k`` actions; None when the episode ended before."""
    return record["risks"][k - 1] if k <= record["T"] else None


def _fmt(value: float | None) -> str:
    if value is None:
        return "ended"
    return "-" if math.isnan(value) else f"{value:.3f}"


def table(records: list[dict]) -> str:
    """The per-episode table (Markdown)."""
    head = ["#", "task", "shift", "ood_score", "ood_type", "gate"]
    head += [f"risk@{k}" for k in CHECKPOINTS] + ["final risk", "alarm at", "truncate saves"]
    head += ["outcome"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for i, r in enumerate(records, start=1):
        shift = r["shift"] if r["level"] is None else f"{r['shift']} L{r['level']}"
        outcome = f"{'success' if r['success'] else 'failure'} ({r['T']} actions)"
        cells = [str(i), str(r["task_id"]), shift, f"{r['ood_score']:.3f}", r["ood_type"]]
        cells.append("open" if r["ood_gate"] else "closed")
        cells += [_fmt(_risk_at(r, k)) for k in CHECKPOINTS] + [_fmt(r["risks"][-1])]
        cells += ["-" if r["alarm_step"] is None else str(r["alarm_step"])]
        cells += ["-" if r["alarm_step"] is None else f"{saved_steps(r)} of {r['T']} steps"]
        cells.append(outcome)
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _label(r: dict) -> str:
    shift = r["shift"] if r["level"] is None else f"{r['shift']} L{r['level']}"
    return f"{shift}, task {r['task_id']}"


def plot_risk_curves(records: list[dict], path: Path, alarm: dict | None) -> None:
    """Risk against step for the admitted episodes; outcomes and alarms marked.

    The left panel is the probability scale, with the alarm threshold; when every curve
    keeps within a narrow band (a quiet run's risks may all lie within a few percent) a
    right panel shows the same curves on a scale fitted to them, so they can be told apart.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    scored = [r for r in records if not all(math.isnan(p) for p in r["risks"])]
    values = np.array([p for r in scored for p in r["risks"] if not math.isnan(p)])
    low, high = (float(values.min()), float(values.max())) if len(values) else (0.0, 1.0)
    zoom = len(values) > 0 and high - low < 0.3
    fig, axes = plt.subplots(
        1, 2 if zoom else 1, figsize=(13 if zoom else 9, 5.2), layout="constrained", squeeze=False
    )
    axes = list(axes[0])
    colors = plt.get_cmap("tab10")
    for ax in axes:
        for i, r in enumerate(scored):
            risks = np.array(r["risks"], dtype=float)
            steps = np.arange(1, len(risks) + 1)
            color = colors(i % 10)
            outcome = "success" if r["success"] else "failure"
            ax.plot(steps, risks, color=color, lw=1.6, label=f"{_label(r)}: {outcome}")
            end = float(risks[-1])
            if r["success"]:
                ax.plot(r["T"], end, "o", ms=9, mfc="none", mec="tab:green", mew=2.2)
            else:
                ax.plot(r["T"], end, "X", ms=10, color="tab:red")
            if r["alarm_step"] is not None:
                k = r["alarm_step"]
                ax.plot(k, risks[k - 1], "v", ms=9, color=color, mec="black")
        ax.set_xlabel("policy actions k")
        ax.set_xlim(0, max(r["T"] for r in records) + 5)
        ax.grid(alpha=0.3)
    main = axes[0]
    if alarm is not None:
        first, last = alarm["steps"]
        main.hlines(alarm["threshold"], first, last, colors="gray", linestyles="--", lw=1.2)
        near_top = alarm["threshold"] > 0.9  # no room above it, under the title: write below
        main.text(
            first,
            alarm["threshold"] + (-0.012 if near_top else 0.012),
            f"conformal alarm threshold {alarm['threshold']:.3f} (alpha {alarm['alpha']}, "
            f"steps {first}-{last})",
            va="top" if near_top else "bottom",
            fontsize=8,
            color="gray",
        )
    main.set_ylabel("failure risk")
    main.set_ylim(-0.02, 1.02)
    if zoom:
        pad = max(0.1 * (high - low), 0.002)
        axes[1].set_ylim(low - pad, high + pad)
        axes[1].set_title(f"the same curves, risk {low:.3f}-{high:.3f}", fontsize=9)
    # Outcome and alarm keys, drawn once and only for what occurs.
    if any(r["success"] for r in scored):
        main.plot([], [], "o", mfc="none", mec="tab:green", mew=2.2, label="end: success")
    if any(not r["success"] for r in scored):
        main.plot([], [], "X", color="tab:red", label="end: failure")
    if any(r["alarm_step"] for r in scored):
        main.plot([], [], "v", color="white", mec="black", label="alarm raised")
    handles, labels = main.get_legend_handles_labels()
    if handles:
        axes[-1].legend(handles, labels, fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    gated = [r for r in records if r not in scored]
    title = "VLA-Scope failure risk of the scripted agent, built-in LIBERO-Spatial scene"
    if gated:
        names = "; ".join(
            f"{_label(r)} ({'success' if r['success'] else 'failure'})" for r in gated
        )
        title += "\n" + textwrap.fill(
            f"not admitted by the OOD gate (no risk score, not a success prediction): {names}",
            width=60 * len(axes) + 50,  # the figure's width in characters of this font size
        )
    fig.suptitle(title, fontsize=9)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_first_frames(records: list[dict], path: Path) -> None:
    """The first observation of each episode (what the OOD characterizer saw)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(records)
    cols = min(n, 4)
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(2.6 * cols, 2.9 * rows), squeeze=False)
    for ax in axes.flat:
        ax.axis("off")
    for i, (ax, r) in enumerate(zip(axes.flat, records, strict=False), start=1):
        ax.imshow(r["first_frame"])
        gate = "OOD" if r["ood_gate"] else "ID"
        ax.set_title(
            f"#{i} {_label(r)}\nscore {r['ood_score']:.2f} -> {gate}, {r['ood_type']}", fontsize=7
        )
    fig.tight_layout()
    fig.savefig(path, dpi=110, bbox_inches="tight", pad_inches=0.08)  # titles not clipped
    plt.close(fig)


def _jsonable(r: dict) -> dict:
    out = {k: v for k, v in r.items() if k != "first_frame"}
    out["risks"] = [None if math.isnan(p) else p for p in r["risks"]]
    return out


def run(args: argparse.Namespace) -> int:
    import time

    import vlascope_gym  # noqa: F401  (registers the env id)
    from vlascope_gym import scoring
    from vlascope_gym.commands import UsageError
    from vlascope_gym.perturb import ShiftSampler

    start = time.monotonic()
    try:
        scorer = scoring.load(args.bundle)
    except (OSError, ValueError) as err:
        raise UsageError(
            f"--bundle {args.bundle}: cannot load it: {err} (`vlascope train DATA --out "
            "MODELS` writes a bundle; the default, 'builtin', is the one shipped in the package)"
        ) from None
    problems = _agent_mismatch(scorer.manifest.get("agent"), args.agent, args.seed)
    if problems:
        raise UsageError(
            f"the bundle {scorer.path} was trained on another agent than --agent {args.agent} "
            f"({'; '.join(problems)}); pass the agent it records (manifest.json 'agent': "
            f"{scorer.manifest['agent']}) or a bundle trained on {args.agent}'s rollouts"
        )
    protocol = ShiftSampler(
        args.tasks, id_per_task=args.id_episodes, ood_per_type=1, seed=args.seed, types=args.types
    )
    print(
        f"{len(protocol)} monitored episodes: tasks {args.tasks}, {args.id_episodes} "
        f"in-distribution and one per shift type ({', '.join(args.types)}) per task; "
        f"bundle {scorer.path}"
    )
    try:
        records = run_episodes(
            protocol.specs,
            str(scorer.path),
            agent=args.agent,
            camera_size=args.camera_size,
            max_steps=args.max_steps,
            seed=args.seed,
            workers=args.workers,
        )
    except ValueError as err:  # e.g. an agent whose dimensions the bundle does not fit
        print(f"vlascope demo: {err}")
        return 2
    alarm = scorer.manifest.get("alarm")
    text = table(records)
    print("\n" + text)
    if alarm is not None:
        print(
            f"\nalarm: conformal threshold {alarm['threshold']:.3f} on the risk, armed at steps "
            f"{alarm['steps'][0]}-{alarm['steps'][1]} (at most {alarm['alpha']:.0%} of "
            "successful rollouts raise it, by calibration)"
        )
        print(truncation_summary(records))
    if not all(r["ood_gate"] for r in records):
        print(
            "gate closed: the characterizer called the input in-distribution, so no risk is "
            "scored ('-'); that is not a prediction of success."
        )
    args.out.mkdir(parents=True, exist_ok=True)
    curves, frames = args.out / "risk_curves.png", args.out / "first_frames.png"
    plot_risk_curves(records, curves, alarm)
    plot_first_frames(records, frames)
    (args.out / "episodes.md").write_text(text + "\n")
    summary = {
        "bundle": str(scorer.path),
        "alarm": alarm,
        "truncation": truncation_summary(records),
        "episodes": list(map(_jsonable, records)),
    }
    (args.out / "episodes.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(f"\nfiles ({time.monotonic() - start:.0f} s):")
    for path in (curves, frames, args.out / "episodes.md", args.out / "episodes.json"):
        print(f"  {path.resolve()}")
    return 0
