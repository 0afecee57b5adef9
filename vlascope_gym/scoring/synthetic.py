"""Synthetic rollout collections whose outcomes are predictable from the paper's signals.

For tests and benchmarks of the scoring pipeline without a simulator or a policy. A
collection follows the paper's protocol (per task: ``n_id`` in-distribution rollouts and
``n_ood`` per shift type) and is *lazy*: rollout ``i`` is generated on access from its own
seed (``SeedSequence(seed, spawn_key=(1, i))``), so a paper-scale set (1,900 rollouts,
``d_h = 4096``, ``T`` up to 220) never has to be in memory at once.

The generative model, chosen so that each stage has something real to learn:

* ``z0``: each half is a fixed random embedding of a low-dimensional latent
  (``r = clip(d_model / 4, 4, 32)``) plus noise of 0.5 per dimension, as pooled token
  embeddings lie near a low-dimensional subspace (with independent noise in every one of
  4,096 dimensions no linear detector generalises from 1,900 examples). Image latent =
  task base (spread 0.25) + noise (0.5) + ``level * shift_strength`` times a unit
  direction of the shift type: 0.7 of a direction all shifts share, which a linear
  detector can find, plus one of its own. Text latent = task instruction + noise, moved
  along a language direction for ``"language"``. Light is correlated with background and
  layout with robot, so types can be confused.
* outcome: a latent execution quality ``q ~ N(0, 1)``; the rollout fails when
  ``q + bias(category) + 0.15 (level - 3) + 0.6 eps > 0``; the biases give failure rates
  from about 27 % (layout) to 77 % (camera), as in the paper. Failures run the whole
  ``budget``; successes stop around ``budget / 2``.
* commands: a smooth approach / grasp / transport / release pattern; higher ``q`` adds
  translation jitter and gripper toggling, growing over the first 27 % of the budget
  (60 of 220 steps).
* representations: task base + type shift + progress drift + ``q`` along a fixed
  failure direction (ramping up over 36 % of the budget) + unit noise, so the cumulative
  mean sharpens the signal as the rollout proceeds.

With these settings, fitting the paper's method at ``d_model = d_h = 4096`` on tasks 1-9
(20 in-distribution and 8 per shift type each) and scoring held-out task 0 gave OOD
ROC-AUC 0.92 (TPR 0.93, FPR 0.40 at the 0.5 gate), type accuracy 0.93 and risk ROC-AUC
0.63 / 0.77 / 0.86 at steps 10 / 30 / 60 (the paper: 0.945; 91 %; 0.685 / 0.768 / 0.850).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.stats import norm

from vlascope_gym.scoring.rollout import Rollout
from vlascope_gym.taxonomy import IN_DISTRIBUTION, SHIFT_TYPES

FAILURE_RATES = {
    IN_DISTRIBUTION: 0.2,
    "background": 0.45,
    "camera": 0.775,
    "language": 0.5,
    "light": 0.4,
    "noise": 0.55,
    "layout": 0.275,
    "robot": 0.6,
}
_NOISE_EPS = 0.6
_TASK_SPREAD = 0.25  # spread of the tasks' image latents
_LATENT_NOISE = 0.5  # per-rollout noise of the image latent
_COMMON = 0.7  # weight of the direction all shifts share
_CORRELATED = {"light": "background", "layout": "robot"}


def _unit(rng: np.random.Generator, d: int) -> np.ndarray:
    v = rng.standard_normal(d)
    return v / np.linalg.norm(v)


class SyntheticRollouts(Sequence):
    """A lazy, deterministic collection of synthetic :class:`Rollout` records.

    Build it with :func:`make_synthetic_rollouts`. ``len`` and indexing work like a list;
    each access regenerates the rollout from its seed (identical every time).
    """

    def __init__(
        self,
        *,
        n_tasks: int,
        n_id: int,
        n_ood: int,
        d_model: int,
        d_h: int,
        budget: int,
        seed: int,
        shift_strength: float,
        signal_strength: float,
        dtype,
    ) -> None:
        for name, v, low in [
            ("n_tasks", n_tasks, 1),
            ("n_id", n_id, 0),
            ("n_ood", n_ood, 0),
            ("d_model", d_model, 2),
            ("d_h", d_h, 2),
            ("budget", budget, 20),
        ]:
            if int(v) != v or v < low:
                raise ValueError(f"{name} must be an integer >= {low}, got {v!r}")
        self.n_tasks, self.n_id, self.n_ood = int(n_tasks), int(n_id), int(n_ood)
        self.d_model, self.d_h, self.budget = int(d_model), int(d_h), int(budget)
        self.seed = int(seed)
        self.shift_strength = float(shift_strength)
        self.signal_strength = float(signal_strength)
        self.dtype = np.dtype(dtype)
        self._per_task = self.n_id + self.n_ood * len(SHIFT_TYPES)
        rng = np.random.default_rng(np.random.SeedSequence(self.seed, spawn_key=(0,)))
        D, H = self.d_model, self.d_h
        # z0 lives near a low-dimensional subspace, as pooled token embeddings do: each half
        # is a fixed random embedding E (D x r) of an r-dimensional latent, plus noise
        r = self.latent_dim = max(4, min(32, D // 4))
        self._embed_image = rng.standard_normal((D, r)) / np.sqrt(r)
        self._embed_text = rng.standard_normal((D, r)) / np.sqrt(r)
        self._task_image = rng.standard_normal((self.n_tasks, r)) * _TASK_SPREAD
        self._task_text = rng.standard_normal((self.n_tasks, r))
        common = _unit(rng, r)
        img = {t: _unit(rng, r) for t in SHIFT_TYPES}
        for t, other in _CORRELATED.items():
            img[t] = 0.6 * img[other] + 0.8 * img[t]
        self._type_image = {
            t: _COMMON * common + np.sqrt(1 - _COMMON**2) * v for t, v in img.items()
        }
        self._language_text = _unit(rng, r)
        self._task_rep = rng.standard_normal((self.n_tasks, H)) * 0.5
        self._task_heading = rng.uniform(-np.pi, np.pi, self.n_tasks)
        self._type_rep = {t: _unit(rng, H) for t in SHIFT_TYPES}
        self._progress_dir = _unit(rng, H)
        self._fail_dir = _unit(rng, H)
        scale = np.sqrt(1.0 + _NOISE_EPS**2)
        self._bias = {c: norm.ppf(r) * scale for c, r in FAILURE_RATES.items()}

    def __len__(self) -> int:
        return self.n_tasks * self._per_task

    def _locate(self, i: int) -> tuple[int, str, int]:
        task, j = divmod(i, self._per_task)
        if j < self.n_id:
            return task, IN_DISTRIBUTION, j
        t, ep = divmod(j - self.n_id, self.n_ood)
        return task, SHIFT_TYPES[t], ep

    def __getitem__(self, i):
        if isinstance(i, slice):
            return [self[j] for j in range(*i.indices(len(self)))]
        i = int(i)
        if i < 0:
            i += len(self)
        if not 0 <= i < len(self):
            raise IndexError(f"rollout index {i} out of range for {len(self)} rollouts")
        return self._generate(i)

    def _generate(self, i: int) -> Rollout:
        task, category, ep = self._locate(i)
        rng = np.random.default_rng(np.random.SeedSequence(self.seed, spawn_key=(1, i)))
        ood = category != IN_DISTRIBUTION
        level = int(rng.integers(1, 6)) if ood else None
        q = rng.standard_normal()
        shift_effect = 0.15 * (level - 3) if ood else 0.0
        failed = q + self._bias[category] + shift_effect + _NOISE_EPS * rng.standard_normal() > 0
        if failed:
            T = self.budget
        else:
            frac = 0.5 + 0.09 * rng.standard_normal() + 0.05 * q
            T = int(np.clip(round(self.budget * frac), int(0.2 * self.budget), self.budget - 1))
        a = self.shift_strength * level if ood else 0.0
        r = self.latent_dim
        img = self._task_image[task] + _LATENT_NOISE * rng.standard_normal(r)
        txt = self._task_text[task] + 0.5 * rng.standard_normal(r)
        if ood:
            img = img + a * self._type_image[category]
            if category == "language":
                txt = txt + 1.5 * a * self._language_text
        z_img = self._embed_image @ img + 0.5 * rng.standard_normal(self.d_model)
        z_txt = self._embed_text @ txt + 0.5 * rng.standard_normal(self.d_model)
        commands = self._commands(rng, task, q, T)
        reps = self._representations(rng, task, category, a, q, T)
        return Rollout(
            rollout_id=f"t{task:02d}-{category}-{ep:03d}",
            task_id=task,
            category=category,
            instruction=f"synthetic task {task}" + (" (rephrased)" * (category == "language")),
            z0=np.concatenate([z_img, z_txt]).astype(self.dtype),
            commands=commands,
            representations=reps,
            success=not failed,
            shift={"type": category, "level": level} if ood else {"type": IN_DISTRIBUTION},
            level=level,
            seed=i,
        )

    def _commands(self, rng, task: int, q: float, T: int) -> np.ndarray:
        steps = np.arange(1, T + 1)
        nominal = self.budget / 2
        phase = steps / nominal
        heading = self._task_heading[task]
        speed = np.where(phase < 0.4, 0.5, np.where(phase < 0.5, 0.05, 0.35))
        sign = np.where(phase < 0.5, 1.0, -1.0)
        ramp = np.minimum(1.0, steps / (0.27 * self.budget))[:, None]
        risk = 1.0 / (1.0 + np.exp(-2.0 * q))
        jitter = (0.05 + self.signal_strength * 0.12 * risk * ramp) * rng.standard_normal((T, 6))
        cmd = np.zeros((T, 7))
        cmd[:, 0] = sign * speed * np.cos(heading)
        cmd[:, 1] = sign * speed * np.sin(heading)
        cmd[:, 2] = np.where(phase < 0.4, -0.2, np.where(phase < 0.6, 0.3, -0.1))
        cmd[:, :6] += jitter
        closed = (phase >= 0.45) & (phase < 0.95)
        p_toggle = (0.004 + self.signal_strength * 0.04 * risk * ramp[:, 0]) * (steps > 1)
        closed ^= np.cumsum(rng.random(T) < p_toggle) % 2 == 1
        cmd[:, 6] = np.where(closed, 0.0, 1.0) + 0.02 * rng.standard_normal(T)
        cmd[:, 6] = np.where(closed, -np.abs(cmd[:, 6]), np.abs(cmd[:, 6]))
        return cmd

    def _representations(self, rng, task, category, a, q, T) -> np.ndarray:
        steps = np.arange(1, T + 1, dtype=np.float64)[:, None]
        base = self._task_rep[task].copy()
        if category != IN_DISTRIBUTION:
            base += 0.7 * a * self._type_rep[category]
        drift = (steps / self.budget) * 2.0 * self._progress_dir
        ramp = np.minimum(1.0, steps / (0.36 * self.budget))
        signal = self.signal_strength * 0.6 * q * ramp * self._fail_dir
        noise = rng.standard_normal((T, self.d_h), dtype=np.float32)
        noise += (base + drift + signal).astype(np.float32)
        return noise.astype(self.dtype, copy=False)

    def materialize(self) -> list[Rollout]:
        """Every rollout, in memory (for small collections)."""
        return [self[i] for i in range(len(self))]


def make_synthetic_rollouts(
    n_tasks: int = 10,
    n_id: int = 50,
    n_ood: int = 20,
    *,
    d_model: int = 4096,
    d_h: int = 4096,
    budget: int = 220,
    seed: int = 0,
    shift_strength: float = 1.0,
    signal_strength: float = 1.0,
    dtype=np.float32,
) -> SyntheticRollouts:
    """A lazy synthetic collection; the defaults are the paper's scale (1,900 rollouts).

    Args:
        n_tasks: tasks (leave-one-task-out groups).
        n_id: in-distribution rollouts per task.
        n_ood: rollouts per task and shift type.
        d_model: half the ``z0`` length; ``d_h``: representation length.
        budget: the action budget (failures run this many actions).
        seed: the seed every random choice flows from.
        shift_strength: scales the input shifts (harder OOD detection below 1).
        signal_strength: scales the failure signal in commands and representations.
        dtype: dtype of ``z0`` and the representations (float32 like a recorded store).

    Example:
        >>> rollouts = make_synthetic_rollouts(n_tasks=2, n_id=3, n_ood=1, d_model=8, d_h=16)
        >>> len(rollouts), rollouts[4].category, rollouts[4].z0.shape
        (20, 'camera', (16,))
    """
    return SyntheticRollouts(
        n_tasks=n_tasks,
        n_id=n_id,
        n_ood=n_ood,
        d_model=d_model,
        d_h=d_h,
        budget=budget,
        seed=seed,
        shift_strength=shift_strength,
        signal_strength=signal_strength,
        dtype=dtype,
    )
