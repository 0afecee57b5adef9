"""An ordinary evaluation loop that also prints VLA-Scope's ``info["failure_risk"]``.

The scripted agent (the package's stand-in for OpenVLA) runs a built-in LIBERO-Spatial
task under a shift; ``RiskMonitorWrapper`` with the bundle shipped in the package adds the
OOD characterization and the streaming failure risk to ``info`` at every step. With
``--early-stop`` the conformal alarm ends predicted failures early (``on_alarm="truncate"``),
which saves their simulation time.

For OpenVLA, swap the agent: ``agents.make("openvla", checkpoint=path)`` and a bundle trained on
OpenVLA's rollouts (``vlascope collect --agent openvla`` then ``vlascope train``).

    python examples/evaluate_with_risk.py [--task 0] [--shift camera] [--level 3]
        [--episodes 3] [--camera-size 256] [--every 10] [--early-stop] [--bundle builtin]
"""

from __future__ import annotations

import argparse

import gymnasium as gym

import vlascope_gym  # noqa: F401  (registers vlascope/LiberoSpatial-v0)
from vlascope_gym import agents
from vlascope_gym.perturb import make_shift
from vlascope_gym.wrappers import RiskMonitorWrapper

parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
parser.add_argument("--task", type=int, default=0, help="LIBERO-Spatial task 0-9")
parser.add_argument("--shift", default="camera", help="'id' or a shift type, e.g. camera")
parser.add_argument("--level", type=int, default=3, help="shift level 1-5")
parser.add_argument("--episodes", type=int, default=3)
parser.add_argument("--camera-size", type=int, default=256, help="the bundle's camera size")
parser.add_argument("--max-steps", type=int, default=220, help="action budget")
parser.add_argument("--every", type=int, default=10, help="print the risk every this many steps")
parser.add_argument("--early-stop", action="store_true", help="truncate at the conformal alarm")
parser.add_argument("--bundle", default="builtin", help="a bundle directory, or 'builtin'")
parser.add_argument("--seed", type=int, default=0)
args = parser.parse_args()

env = gym.make(
    "vlascope/LiberoSpatial-v0",
    task_id=args.task,
    camera_size=args.camera_size,
    max_steps=args.max_steps,
)
env = make_shift(env, args.shift, None if args.shift == "id" else args.level)
agent = agents.make("scripted", seed=args.seed)  # any of agents.available()
env = RiskMonitorWrapper(
    env,
    agent=agent,
    scorer=args.bundle,
    alarm="conformal" if args.early_stop else None,
    on_alarm="truncate" if args.early_stop else "flag",
)

for episode in range(args.episodes):
    obs, info = env.reset(seed=args.seed + episode)
    agent.reset()  # after env.reset: the agent's first act() captures z0 for the monitor
    shift = info["shift"]
    name = shift["type"] if "level" not in shift else f"{shift['type']} level {shift['level']}"
    print(f"\nepisode {episode} ({name}): '{obs['instruction']}'")
    done = False
    while not done:
        step = agent.act(obs)
        obs, reward, terminated, truncated, info = env.step(step.action)
        done = terminated or truncated
        if info["risk_step"] == 1:
            print(
                f"  OOD score {info['ood_score']:.3f}, predicted type {info['ood_type']}, "
                f"gate {'open' if info['ood_gate'] else 'closed (no risk score)'}"
            )
        if info["risk_step"] % args.every == 0 or done:
            print(f"  step {info['risk_step']:3d}  failure_risk {info['failure_risk']:.3f}")
    if info["alarm"] and truncated and not info["success"]:
        outcome = f"stopped by the alarm after {info['risk_step']} actions"
    else:
        outcome = "success" if info["success"] else "failure"
        outcome += f" after {info['risk_step']} actions"
    print(f"  -> {outcome}")
env.close()
