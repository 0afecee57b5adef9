"""Per-step overhead of RiskMonitorWrapper over the bare step of the built-in scene.

The same episode (task, initial state, seed, the oracle's actions) is run ``--repeats``
times in each of two ways (and a third, below), alternating:

- ``bare``: ``env.step(action)`` on the 256 px scene (physics and rendering);
- ``monitored``: the same env under ``RiskMonitorWrapper``, fed the agent step as the
  action (command, representation of the bundle's ``d_h``, ``z0`` at the first step).

Reported: the median step time of each, their ratio (end-to-end, measured in this run),
and the wrapper's own cost per step measured directly (monitored step minus the inner
step it contains, timed by a thin wrapper between the two), as a fraction of the bare
step's median. The target is under 1 %. Also reported: the session's share of that
(its ``check`` and ``commit``, timed inside the monitor by wrapping the two methods of
``monitor.session``) and the monitor's work beyond it (target <= 15 us: reading the step,
the info dict, the alarm; the validation is the session's), and ``session.update`` on the
same inputs in a second session right after each step, for reference. A third kind of
episode, ``passthrough`` (:class:`PassThrough`: a wrapper that only unwraps the step and
calls a no-op session's ``check`` and ``commit``, timed the same way), gives the floor of
the beyond-the-session figure: the timing apparatus and the return through a Python frame
after a cache-cold inner step; the monitor's work net of it is reported too. Right after a
rendered physics step the caches hold the simulator's data, so all of these are far above
the same calls in a tight loop. BLAS runs on one thread.
End-to-end ratios of an 80 ms step on a busy CPU are noisier than a sub-millisecond
effect; the direct cost is the figure to rely on.

By default the bundle is fitted here on synthetic rollouts with the scripted agent's
dimensions (z0 = 512, d_h = 256) and the gate is off, so every step is scored (the worst
case); ``--bundle builtin`` or a directory measures a real one.

    python benchmarks/monitor_overhead.py [--camera-size 256] [--steps 120] [--repeats 5]
        [--d-h 256] [--bundle DIR] [--json F]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import tempfile
import time

import gymnasium as gym
import numpy as np
from threadpoolctl import threadpool_limits
from tqdm import tqdm

import vlascope_gym  # noqa: F401  (registers the env id)
from vlascope_gym import scoring
from vlascope_gym.agents import AgentStep
from vlascope_gym.agents.oracle import OracleAgent
from vlascope_gym.wrappers import RiskMonitorWrapper

TARGET_OVERHEAD = 0.01
TARGET_BEYOND_SESSION_US = 15.0


class NoSession:
    """A session that checks and adds nothing (for :class:`PassThrough`)."""

    def check(self, command, representation):
        return None

    def commit(self, checked):
        return math.nan


class PassThrough(gym.Wrapper):
    """The least a monitoring wrapper does: unwrap the agent step, call its session's
    ``check`` before the inner step and ``commit`` after, and return the inner step as it
    is. Timed the same way as the monitor (the same :class:`InnerTimer` below it, the same
    timed session calls), its cost beyond the session is the floor of that measurement:
    the timing itself and the return through a Python frame after a cache-cold inner step,
    which no work in the monitor can remove."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.session = NoSession()

    def step(self, action):
        session = self.session
        checked = session.check(action.command, action.representation)
        out = self.env.step(action.action)
        session.commit(checked)
        return out


class InnerTimer(gym.Wrapper):
    """Times the inner step, so that the monitor's own share is total minus this."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.last = 0.0

    def step(self, action):
        start = time.perf_counter()
        out = self.env.step(action)
        self.last = time.perf_counter() - start
        return out


def time_calls(session, spent: list[float]) -> None:
    """Add the time of ``session.check`` and ``session.commit`` calls to ``spent[0]``."""
    check, commit = session.check, session.commit

    def timed_check(*a):
        start = time.perf_counter()
        out = check(*a)
        spent[0] += time.perf_counter() - start
        return out

    def timed_commit(*a):
        start = time.perf_counter()
        out = commit(*a)
        spent[0] += time.perf_counter() - start
        return out

    session.check, session.commit = timed_check, timed_commit


def timed_steps(wrapper, timer, actions, reps, z0, spent, seed):
    """One episode through ``wrapper``: ``(k, command, total, own)`` per step, ``own`` being
    the step's time outside the inner step (``spent[0]`` is zeroed before each)."""
    wrapper.reset(seed=seed, options={"init_state_id": 0})
    for k, (action, command) in enumerate(actions):
        step = AgentStep(action, command, reps[k], z0 if k == 0 else None)
        spent[0] = 0.0
        start = time.perf_counter()
        wrapper.step(step)
        total = time.perf_counter() - start
        yield k, command, total, total - timer.last


def bundle_for(args) -> scoring.Scorer:
    if args.bundle:
        return scoring.load(args.bundle)
    rollouts = scoring.make_synthetic_rollouts(
        n_tasks=3, n_id=6, n_ood=3, d_model=args.d_h, d_h=args.d_h, budget=60, seed=args.seed
    )
    model = scoring.VLAScope(n_components=min(32, args.d_h)).fit(rollouts)
    return scoring.load(model.export(tempfile.mkdtemp(prefix="monitor-bench-")))


def main() -> int:
    with threadpool_limits(1):  # the scoring target's setting (and the paper's)
        return _main()


def _main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--camera-size", type=int, default=256)
    parser.add_argument("--task", type=int, default=0)
    parser.add_argument("--steps", type=int, default=120, help="steps per episode")
    parser.add_argument("--repeats", type=int, default=5, help="episodes of each kind")
    parser.add_argument("--d-h", type=int, default=256, help="synthetic bundle's d_h and d_model")
    parser.add_argument("--bundle", help="a bundle directory or 'builtin' (default: synthetic)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", help="write the results here")
    args = parser.parse_args()

    scorer = bundle_for(args)
    rng = np.random.default_rng(args.seed)
    z0 = rng.standard_normal(scorer.z0_dim)
    reps = rng.standard_normal((args.steps, scorer.d_h)).astype(np.float32)

    base = gym.make("vlascope/LiberoSpatial-v0", task_id=args.task, camera_size=args.camera_size)
    timer = InnerTimer(base)
    monitor = RiskMonitorWrapper(timer, scorer=scorer, gate=False)
    oracle = OracleAgent(base)

    # The oracle's actions for the episode, recorded once, replayed identically in every run.
    obs, _ = base.reset(seed=args.seed, options={"init_state_id": 0})
    oracle.reset()
    actions = []
    for _ in range(args.steps):
        step = oracle.act(obs)
        actions.append((step.action, step.command))
        obs, _, terminated, truncated, _ = base.step(step.action)
        if terminated or truncated:
            break
    n = len(actions)

    passthrough, pt_spent = PassThrough(timer), [0.0]
    time_calls(passthrough.session, pt_spent)  # its session lives as long as it does
    bare, monitored, direct, alone, inside, beyond, floor = [], [], [], [], [], [], []
    for _ in tqdm(range(args.repeats), desc="episode triples"):
        base.reset(seed=args.seed, options={"init_state_id": 0})
        for action, _ in actions:
            start = time.perf_counter()
            base.step(action)
            bare.append(time.perf_counter() - start)
        for k, _, _, own in timed_steps(passthrough, timer, actions, reps, z0, pt_spent, args.seed):
            if k:  # as for the monitor: the first step (which opens its session) is left out
                floor.append(own - pt_spent[0])
        reference, spent = None, [0.0]
        for k, command, total, own in timed_steps(
            monitor, timer, actions, reps, z0, spent, args.seed
        ):
            monitored.append(total)
            direct.append(own)
            if reference is None:  # the first step opened the session: time its two calls
                reference = scorer.session(monitor.characterization)
                time_calls(monitor.session, spent)
            else:
                inside.append(spent[0])
                beyond.append(own - spent[0])
            h = reps[k].copy()  # a fresh array, as the policy's output would be
            start = time.perf_counter()
            reference.update(command, h)
            alone.append(time.perf_counter() - start)

    bare_ms = 1e3 * statistics.median(bare)
    mon_ms = 1e3 * statistics.median(monitored)
    direct_us = 1e6 * statistics.median(direct)
    q1, _, q3 = statistics.quantiles([1e6 * d for d in direct], n=4)
    fraction = direct_us / (1e3 * bare_ms)
    alone_us = 1e6 * statistics.median(alone)
    inside_us = 1e6 * statistics.median(inside)
    beyond_us = 1e6 * statistics.median(beyond)
    floor_us = 1e6 * statistics.median(floor)
    results = {
        "camera_size": args.camera_size,
        "steps_per_episode": n,
        "repeats": args.repeats,
        "z0_dim": scorer.z0_dim,
        "d_h": scorer.d_h,
        "bare_step_ms_median": bare_ms,
        "monitored_step_ms_median": mon_ms,
        "end_to_end_ratio": mon_ms / bare_ms,
        "direct_overhead_us_median": direct_us,
        "direct_overhead_us_iqr": [q1, q3],
        "direct_overhead_fraction": fraction,
        "verdict": "meets" if fraction < TARGET_OVERHEAD else "misses",
        "session_in_monitor_us_median": inside_us,
        "beyond_session_us_median": beyond_us,
        "passthrough_beyond_session_us_median": floor_us,
        "beyond_session_net_of_passthrough_us": beyond_us - floor_us,
        "session_update_alone_us_median": alone_us,
        "load_average": list(os.getloadavg()),
    }
    print(
        f"\n{args.camera_size} px, {n} steps x {args.repeats} episodes each, bundle z0 "
        f"{scorer.z0_dim}, d_h {scorer.d_h}, every step scored"
    )
    print(f"bare step       median {bare_ms:8.3f} ms")
    print(f"monitored step  median {mon_ms:8.3f} ms   ratio {mon_ms / bare_ms:.4f} (end to end)")
    print(
        f"monitor's own work: median {direct_us:.1f} us per step (IQR {q1:.1f}-{q3:.1f}), "
        f"{100 * fraction:.3f} % of the bare step; {results['verdict']} the "
        f"{100 * TARGET_OVERHEAD:.0f} % target"
    )
    print(
        f"of which the session (check + commit): median {inside_us:.1f} us; the monitor's own "
        f"work beyond it: median {beyond_us:.1f} us (target <= {TARGET_BEYOND_SESSION_US:.0f}"
        f" us); session.update in a second session after each step {alone_us:.1f} us; load "
        f"average {os.getloadavg()[0]:.2f}"
    )
    print(
        f"a pass-through wrapper timed the same way (unwrap the step, call a no-op session's "
        f"check and commit): median {floor_us:.1f} us beyond its session, the floor of this "
        f"measurement; the monitor's work beyond the session net of it: "
        f"{beyond_us - floor_us:.1f} us"
    )
    if args.json:
        with open(args.json, "w", encoding="utf-8") as f:
            json.dump(results, f, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
