"""Monitor your own Gymnasium env and policy with VLA-Scope: record, train, then watch the risk.

The env here is Gymnasium's MountainCarContinuous (no robot, no images), perturbed by a
wrapper you would write for your own shifts; the policy is a hand-written energy-pumping
controller that exposes what a VLA exposes: a 7-D command, an internal state vector (the
"representation") and an initial embedding ``z0``. A scorer bundle must match the agent's
dimensions, so the example trains one on this agent's own rollouts with the package API:

1. record rollouts (in distribution and under two shifts) with ``RolloutRecorder``;
2. fit ``scoring.VLAScope`` on them (leave-one-task-out check first) and export a bundle;
3. run new episodes under ``RiskMonitorWrapper`` and print ``info["failure_risk"]``.

    python examples/wrap_your_env.py [--episodes 20] [--out vlascope_out/wrap_your_env]
"""

from __future__ import annotations

import argparse
import math
import shutil
from pathlib import Path

import gymnasium as gym
import numpy as np

from vlascope_gym import scoring
from vlascope_gym.agents import AgentStep
from vlascope_gym.data import RolloutDataset
from vlascope_gym.wrappers import RiskMonitorWrapper, RolloutRecorder

parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
parser.add_argument("--episodes", type=int, default=20, help="per task and category")
parser.add_argument("--budget", type=int, default=160, help="action budget per episode")
parser.add_argument("--out", type=Path, default=Path("vlascope_out/wrap_your_env"))
parser.add_argument("--seed", type=int, default=0)
args = parser.parse_args()

# Three "tasks" (leave-one-task-out needs several): how fast the car must top the hill.
TASKS = {0: 0.0, 1: 0.005, 2: 0.01}
INSTRUCTION = "drive the car up the hill"


# --- 1. Your env, with your perturbations named by the package's shift types -------------
class ShiftedMountainCar(gym.Wrapper):
    """MountainCarContinuous under a shift; ``info`` says the task, the shift and success.

    ``noise``: the velocity reading gets Gaussian noise (sd 0.01 x level).
    ``robot``: a weaker motor (force x 0.62 - 0.04 level) and a start up the right slope.
    """

    def __init__(self, task_id: int, shift: str = "id", level: int | None = None):
        env = gym.make(
            "MountainCarContinuous-v0", goal_velocity=TASKS[task_id], max_episode_steps=args.budget
        )
        super().__init__(env)
        # The rollout store keeps 7-D env actions (a robot arm's); this env reads the first.
        self.action_space = gym.spaces.Box(-1.0, 1.0, (7,), np.float32)
        self.task_id, self.shift, self.level = task_id, shift, level

    def _obs(self, obs):
        if self.shift == "noise":
            obs = obs.copy()
            obs[1] += 0.01 * self.level * self.rng.standard_normal()
        return obs

    def _info(self, info, success):
        record = {"type": self.shift}
        if self.shift != "id":
            record.update(level=self.level, params={"level": self.level})
        return {**info, "task_id": self.task_id, "shift": record, "success": success}

    def reset(self, *, seed=None, options=None):
        obs, info = self.env.reset(seed=seed, options=options)
        self.rng = np.random.default_rng(seed)
        if self.shift == "robot":
            self.env.unwrapped.state = np.array([self.rng.uniform(-0.35, -0.3), 0.0])
            obs = self.env.unwrapped.state.astype(np.float32)
        return self._obs(obs), self._info(info, False)

    def step(self, action):
        action = np.asarray(action[:1], np.float32)
        if self.shift == "robot":
            action = action * (0.62 - 0.04 * self.level)
        obs, reward, terminated, truncated, info = self.env.step(action)
        return self._obs(obs), reward, terminated, truncated, self._info(info, terminated)


# --- 2. Your agent, following the VLAAgent protocol -----------------------------------------
class EnergyPumpAgent:
    """Pushes in the direction of motion. ``command`` uses the 7-D layout
    ``[tx, ty, tz, rx, ry, rz, g]``: the force as ``tx`` and the push direction as the
    "gripper" (so its switching rate is a feature); ``representation`` (8) is its state;
    ``initial`` (2 x 4) embeds the first observation and the task."""

    def __init__(self, goal_velocity: float):
        self.goal_velocity = goal_velocity
        self.last_step = None

    def reset(self):
        self.k, self.switches, self.direction = 0, 0, 1.0
        self.last_step = None

    def act(self, obs):
        pos, vel = float(obs[0]), float(obs[1])
        direction = 1.0 if vel >= 0 else -1.0
        self.switches += direction != self.direction and self.k > 0
        self.direction = direction
        self.k += 1
        command = np.array([direction, 0, 0, 0, 0, 0, (direction + 1) / 2], np.float32)
        energy = 0.5 * (100 * vel) ** 2 + 2.5 * math.sin(3 * pos)
        representation = np.array(
            [pos, 100 * vel, energy, direction, self.k / args.budget, abs(100 * vel),
             self.switches / self.k, 1.0], np.float32,
        )  # fmt: skip
        initial = None
        if self.k == 1:
            x = 10 * (pos + 0.5)  # the valley's bottom is near -0.5; scaled to order 1
            image = [x, 100 * vel, abs(100 * vel), x**2]
            text = [100 * self.goal_velocity, 1.0, 0.0, 0.0]
            initial = np.array(image + text, np.float32)
        action = np.array([direction, 0, 0, 0, 0, 0, 0], np.float32)
        self.last_step = AgentStep(action, command, representation, initial)
        return self.last_step


def run_episode(env, agent, seed):
    obs, info = env.reset(seed=seed)
    agent.reset()
    done = False
    while not done:
        obs, _, terminated, truncated, info = env.step(agent.act(obs).action)
        done = terminated or truncated
    return info


# --- 3. Record this agent's rollouts ---------------------------------------------------------
store = args.out / "rollouts"
shutil.rmtree(store, ignore_errors=True)
rng = np.random.default_rng(args.seed)
for task_id, goal_velocity in TASKS.items():
    agent = EnergyPumpAgent(goal_velocity)
    for category in ("id", "noise", "robot"):
        for i in range(args.episodes):
            level = None if category == "id" else 1 + i % 5
            env = RolloutRecorder(
                ShiftedMountainCar(task_id, category, level),
                agent=agent,
                path=store,
                instruction=INSTRUCTION,
                id_prefix=f"t{task_id}-{category}",
            )
            run_episode(env, agent, seed=int(rng.integers(2**31)))
rollouts = RolloutDataset(store)
failed = {
    c: f"{np.mean(~rollouts.successes[rollouts.categories == c]):.0%}"
    for c in ("id", "noise", "robot")
}
print(f"recorded {len(rollouts)} rollouts in {store}; failure rate by category: {failed}")

# --- 4. Train on them: cross-validate (held-out tasks), then fit on all and export --------
model = scoring.VLAScope(k_min=10, n_components=4)
report = scoring.cross_validate(rollouts, model)
auc_ood, auc_60 = report.ood["roc_auc"], report.risk_at(60)["roc_auc"]  # None if undefined
print(f"leave-one-task-out: OOD ROC-AUC {auc_ood}, failure-risk ROC-AUC at step 60 {auc_60}")
bundle = model.fit(rollouts).export(args.out / "bundle")
print(f"bundle: {bundle}")

# --- 5. Monitor new episodes ---------------------------------------------------------------------
print(f"\n{'shift':<9} {'ood_score':>9} {'type':<6} {'gate':<5} {'risk@30':>7} {'risk@60':>7} "
      f"{'final':>6}  outcome")  # fmt: skip
for category, level in (("id", None), ("noise", 4), ("robot", 2), ("robot", 5)):
    agent = EnergyPumpAgent(TASKS[0])
    env = RiskMonitorWrapper(ShiftedMountainCar(0, category, level), agent=agent, scorer=bundle)
    obs, info = env.reset(seed=10_000 + (level or 0))
    agent.reset()
    risks, done = {}, False
    while not done:
        obs, _, terminated, truncated, info = env.step(agent.act(obs).action)
        risks[info["risk_step"]] = info["failure_risk"]
        done = terminated or truncated
    outcome = f"{'success' if info['success'] else 'failure'} after {info['risk_step']} actions"
    name = category if level is None else f"{category} L{level}"
    r30, r60 = risks.get(30, math.nan), risks.get(60, math.nan)
    print(f"{name:<9} {info['ood_score']:>9.3f} {info['ood_type']:<6} {info['ood_gate']!s:<5} "
          f"{r30:>7.3f} {r60:>7.3f} {info['failure_risk']:>6.3f}  {outcome}")  # fmt: skip
