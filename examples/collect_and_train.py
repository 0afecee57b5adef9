"""From nothing to a bundle: collect rollouts under the shift protocol, evaluate VLA-Scope on
held-out tasks, calibrate the conformal alarm, export the bundle and monitor with it.

The same steps as ``vlascope collect`` + ``vlascope evaluate`` + ``vlascope train``, written
out with the package API. The defaults are small (a few minutes on 2 CPU cores); the
paper's protocol is ``--tasks 0-9 --id-per-task 50 --ood-per-type 20``.

    python examples/collect_and_train.py [--agent scripted] [--tasks 0-3] [--id-per-task 3]
        [--ood-per-type 2] [--camera-size 128] [--workers 2] [--out vlascope_out/collect_and_train]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import gymnasium as gym
import numpy as np

import vlascope_gym  # noqa: F401  (registers vlascope/LiberoSpatial-v0)
from vlascope_gym import agents, scoring
from vlascope_gym.commands.options import parse_tasks, parse_types
from vlascope_gym.data import RolloutDataset
from vlascope_gym.perturb import ShiftSampler
from vlascope_gym.runs import collect
from vlascope_gym.scoring.conformal import calibrate_alarm
from vlascope_gym.wrappers import RiskMonitorWrapper

parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
parser.add_argument("--agent", default="scripted", choices=["scripted", "oracle"])
parser.add_argument("--tasks", type=parse_tasks, default="0-3", help="e.g. 0-9 (at least 3)")
parser.add_argument("--id-per-task", type=int, default=3)
parser.add_argument("--ood-per-type", type=int, default=2)
parser.add_argument("--types", type=parse_types, default="all", help="e.g. camera,light")
parser.add_argument("--camera-size", type=int, default=128)
parser.add_argument("--max-steps", type=int, default=220, help="action budget")
parser.add_argument("--workers", type=int, default=1)
parser.add_argument("--components", type=int, default=32, help="PCA components (paper: 32)")
parser.add_argument("--alpha", type=float, default=0.1, help="conformal alarm level")
parser.add_argument("--seed", type=int, default=0)
parser.add_argument("--out", type=Path, default=Path("vlascope_out/collect_and_train"))
args = parser.parse_args()
if (
    len(args.tasks) < 3
):  # every held-out fold trains on >= 2 tasks (the type classifier's inner LOTO)
    parser.error(f"--tasks: leave-one-task-out needs at least 3 tasks, got {args.tasks}")

# --- 1. Collect: the protocol's episodes, each recorded as one HDF5 file (resumable) -----
protocol = ShiftSampler(
    args.tasks, args.id_per_task, args.ood_per_type, seed=args.seed, types=args.types
)
store = args.out / "rollouts"
print(f"collecting {protocol} into {store}")
collect(
    protocol,
    store,
    agent=args.agent,
    camera_size=args.camera_size,
    max_steps=args.max_steps,
    workers=args.workers,
)
rollouts = RolloutDataset(store)
for category in np.unique(rollouts.categories):
    members = rollouts.categories == category
    rate = rollouts.successes[members].mean()
    print(f"  {category:<10} {members.sum():3d} rollouts, {rate:.0%} success")

# --- 2. Evaluate on held-out tasks (leave-one-task-out), as the paper does ----------------
model = scoring.VLAScope(n_components=args.components)
report = scoring.cross_validate(rollouts, model, progress=True)
print(f"OOD detection ROC-AUC {report.ood['roc_auc']}, type accuracy {report.ood['type_accuracy']}")
for step in (10, 30, 60):
    r = report.risk_at(step)
    counts = f"{r['n_failure']} failures, {r['n_success']} successes still running"
    print(f"failure risk at step {step}: ROC-AUC {r['roc_auc']} ({counts})")

# --- 3. The conformal alarm, from the held-out predictions of successful rollouts ---------
try:
    alarm = calibrate_alarm(report.predictions, alpha=args.alpha, steps=(model.k_min, 60))
    print(f"conformal alarm: threshold {alarm.threshold_:.3f} (alpha {args.alpha}, n = {alarm.n_})")
    alarm_entry = alarm.to_manifest()
except ValueError as err:  # too few successful shifted rollouts for this alpha
    print(f"no conformal alarm: {err}")
    alarm_entry = None

# --- 4. Fit on every task and export the bundle (ONNX + manifest, no pickle) --------------
bundle = model.fit(rollouts).export(args.out / "bundle", alarm=alarm_entry)
scorer = scoring.load(bundle)
print(f"bundle: {bundle} ({scorer})")

# --- 5. Monitor one new episode with it (a seed the protocol did not use) -----------------
spec = protocol[-1]
env = spec.wrap(
    gym.make(
        "vlascope/LiberoSpatial-v0",
        task_id=spec.task_id,
        camera_size=args.camera_size,
        max_steps=args.max_steps,
    )
)
# agents.make builds any registered agent by name; the oracle reads its env's simulator.
config = {"seed": args.seed} if args.agent == "scripted" else {"env": env}
agent = agents.make(args.agent, **config)
env = RiskMonitorWrapper(env, agent=agent, scorer=scorer, gate=False)
obs, info = env.reset(seed=10**6 + args.seed, options={"init_state_id": spec.init_state_id})
agent.reset()
done = False
while not done:
    obs, _, terminated, truncated, info = env.step(agent.act(obs).action)
    done = terminated or truncated
    if info["risk_step"] in (10, 30, 60):
        print(f"  step {info['risk_step']}: failure_risk {info['failure_risk']:.3f}")
print(
    f"{spec.type} episode: OOD score {info['ood_score']:.3f} ({info['ood_type']}), "
    f"{'success' if info['success'] else 'failure'} after {info['risk_step']} actions"
)
