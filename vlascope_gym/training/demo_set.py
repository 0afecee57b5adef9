"""A demonstration store as behaviour-cloning arrays.

Each step of a successful demonstration becomes one example: the frame the oracle acted on
(``frames[t]``, the observation before command ``t``), through
:func:`~vlascope_gym.agents.openvla_preprocessing.openvla_libero_image` without its crop
(rotate 180, JPEG round trip, Lanczos to 224: what ``OpenVLAAgent`` computes at inference
before its center crop; the trainer crops at random instead), the command (OpenVLA's 7-D
convention), and the instruction's prompt tokens ending with token 29871, as
``OpenVLAAgent.prepare_inputs`` builds them.

No-op steps (a command whose six motion dimensions are all but zero, norm below 1e-4, and
whose gripper command equals the previous step's) can be left out as OpenVLA leaves them
out of its LIBERO data (its ``libero_*_no_noops`` datasets), but are kept by default. For
the oracle they are the waits while its fingers close or open, and the waits are what
teaches a memoryless policy to wait there: left out, the policy saw a closing hand labelled
"lift" only, lifted before the fingers had closed and solved 0 of 10 unseen episodes of
task 0; kept, with the oracle lifting once its fingers are nearly closed, 10 of 10.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["DemoSet", "load_demo_set", "noop_steps"]

NOOP_THRESHOLD = 1e-4
"""OpenVLA's: a command whose motion dimensions' norm is below this may be a no-op."""


def noop_steps(commands: np.ndarray, threshold: float = NOOP_THRESHOLD) -> np.ndarray:
    """Which steps of one demonstration's ``(T, 7)`` commands are no-ops, OpenVLA's way.

    A step is a no-op if its six motion dimensions' norm is below ``threshold`` and its
    gripper command equals the previous step's (the first step: the motion alone), so a
    step that only opens or closes the gripper stays.

    Example:
        >>> import numpy as np
        >>> c = np.array([[0, 0, 0, 0, 0, 0, 1], [0.2, 0, 0, 0, 0, 0, 1],
        ...               [0, 0, 0, 0, 0, 0, 0], [0, 0, 0, 0, 0, 0, 0]], float)
        >>> noop_steps(c).tolist()
        [True, False, False, True]
    """
    c = np.asarray(commands, dtype=np.float64)
    if c.ndim != 2 or c.shape[1] != 7:
        raise ValueError(f"commands must have shape (T, 7), got {c.shape}")
    still = np.linalg.norm(c[:, :6], axis=1) < threshold
    same_gripper = np.ones(len(c), dtype=bool)
    same_gripper[1:] = c[1:, 6] == c[:-1, 6]
    return still & same_gripper


@dataclass
class DemoSet:
    """Examples of a demonstration store, in rollout order.

    Attributes:
        images: ``(N, 224, 224, 3)`` uint8, uncropped.
        commands: ``(N, 7)`` float64.
        prompt_index: ``(N,)`` index into ``prompts``.
        prompts: the distinct prompts' token ids (each ending with 29871).
        tasks, init_states: ``(N,)`` int.
        rollout_ids: the demonstrations used, and ``dropped`` the failed ones left out.
        trajectories: each demonstration's commands as used (without its no-ops if
            they were left out).
        noops_dropped: no-op steps left out (:func:`noop_steps`; 0 unless asked).
    """

    images: np.ndarray
    commands: np.ndarray
    prompt_index: np.ndarray
    prompts: list[np.ndarray]
    tasks: np.ndarray
    init_states: np.ndarray
    rollout_ids: list[str]
    dropped: list[str]
    trajectories: list[np.ndarray]
    noops_dropped: int = 0

    def __len__(self) -> int:
        return len(self.commands)

    def split(self, held_out_init_states: Iterable[int]) -> tuple[np.ndarray, np.ndarray]:
        """Example indices ``(train, held_out)``: held out are the given initial states'."""
        held = np.isin(self.init_states, np.fromiter(held_out_init_states, dtype=np.int64))
        return np.flatnonzero(~held), np.flatnonzero(held)


def load_demo_set(
    store: str | Path,
    tokenizer: Any,
    *,
    progress: bool = True,
    limit: int | None = None,
    threads: int = 1,
    drop_noops: bool = False,
) -> DemoSet:
    """Read a store made by ``vlascope demos`` (any store with frames and 7-D commands).

    Args:
        store: the store directory.
        tokenizer: the checkpoint's tokenizer (``processor.tokenizer``).
        progress: a progress bar over the demonstrations.
        limit: read at most this many successful demonstrations (for smoke tests).
        threads: frames preprocessed at once (Pillow's JPEG and resampling release the
            GIL); the result does not depend on it.
        drop_noops: leave out the no-op steps (:func:`noop_steps`), as OpenVLA does
            with its LIBERO data (off by default: see the module's docstring).
    """
    from concurrent.futures import ThreadPoolExecutor

    from tqdm.auto import tqdm

    from vlascope_gym.agents.action_tokens import EMPTY_TOKEN_ID
    from vlascope_gym.agents.openvla import openvla_prompt
    from vlascope_gym.agents.openvla_preprocessing import openvla_libero_image
    from vlascope_gym.data.dataset import RolloutDataset

    if isinstance(threads, bool) or not isinstance(threads, int) or not 1 <= threads <= 256:
        raise ValueError(f"threads must be an int in 1-256, got {threads!r}")
    if not isinstance(drop_noops, bool):
        raise ValueError(f"drop_noops must be True or False, got {drop_noops!r}")
    ds = RolloutDataset(store)
    if ds.manifest.frames is None:
        raise ValueError(
            f"{store} holds no frames; record demonstrations with `vlascope demos` (or "
            "`vlascope collect --frames`)"
        )
    keep = [i for i, ok in enumerate(ds.successes) if ok]
    dropped = [ds.rollout_ids[i] for i, ok in enumerate(ds.successes) if not ok]
    if limit is not None:
        keep = keep[:limit]
    if not keep:
        raise ValueError(f"{store} holds no successful demonstration to learn from")
    n = int(sum(ds.lengths[i] for i in keep))
    images = np.empty((n, 224, 224, 3), np.uint8)
    commands = np.empty((n, 7), np.float64)
    prompt_index = np.empty(n, np.int64)
    tasks = np.empty(n, np.int64)
    init_states = np.empty(n, np.int64)
    prompts: dict[str, int] = {}
    prompt_ids: list[np.ndarray] = []
    trajectories = []
    at = noops = 0
    pool = ThreadPoolExecutor(threads)

    def uncropped(frame: np.ndarray) -> np.ndarray:
        return openvla_libero_image(frame, center_crop_image=False)

    try:
        for i in tqdm(keep, desc="demonstrations", unit="demo", disable=not progress):
            rollout, info = ds[i], ds.info[i]
            if rollout.commands.ndim != 2 or rollout.commands.shape[1] != 7:
                raise ValueError(
                    f"{info.path}: commands of shape {rollout.commands.shape}; behaviour cloning "
                    "needs OpenVLA's 7-D commands"
                )
            frames = ds.frames(i)
            T = rollout.T
            if len(frames) != T + 1:
                raise ValueError(
                    f"{info.path}: {len(frames)} frames for {T} steps; expected T + 1 (the reset "
                    "observation and one per step)"
                )
            if info.init_state_id is None:
                raise ValueError(f"{info.path} has no init_state_id; the split needs it")
            if rollout.instruction not in prompts:
                ids = tokenizer(openvla_prompt(rollout.instruction))["input_ids"]
                if ids[-1] != EMPTY_TOKEN_ID:
                    ids = [*ids, EMPTY_TOKEN_ID]
                prompts[rollout.instruction] = len(prompt_ids)
                prompt_ids.append(np.asarray(ids, np.int64))
            moving = ~noop_steps(rollout.commands) if drop_noops else np.ones(T, bool)
            used = np.flatnonzero(moving)
            noops += T - len(used)
            for t, image in enumerate(pool.map(uncropped, [frames[j] for j in used])):
                images[at + t] = image
            k = len(used)
            commands[at : at + k] = rollout.commands[used]
            prompt_index[at : at + k] = prompts[rollout.instruction]
            tasks[at : at + k] = rollout.task_id
            init_states[at : at + k] = info.init_state_id
            if k:  # a demonstration of waits only adds nothing (and no statistics)
                trajectories.append(np.asarray(rollout.commands[used], np.float64))
            at += k
    finally:
        pool.shutdown()
    images, commands, prompt_index = images[:at], commands[:at], prompt_index[:at]
    tasks, init_states = tasks[:at], init_states[:at]
    if not np.all(np.isfinite(commands)):
        raise ValueError(f"{store}: the commands hold non-finite values")
    return DemoSet(
        images=images,
        commands=commands,
        prompt_index=prompt_index,
        prompts=prompt_ids,
        tasks=tasks,
        init_states=init_states,
        rollout_ids=[ds.rollout_ids[i] for i in keep],
        dropped=dropped,
        trajectories=trajectories,
        noops_dropped=noops,
    )
