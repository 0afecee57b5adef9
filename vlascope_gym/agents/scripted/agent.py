"""The scripted agent: a perception-driven pick-and-place policy that stands in for OpenVLA.

It sees what a VLA sees (the ``agentview`` image, the instruction, ``robot_state``), finds
the objects in the image (:mod:`.perception`), reads which bowl is meant
(:mod:`.instruction`, :mod:`.grounding`), keeps a belief about where the target and the
goal are (re-estimated at every step while it approaches, frozen once its own hand hides
them) and moves with :class:`~.motion.PickAndPlace`. On the first frame it checks its
camera against the landmarks it knows and refits it if they disagree
(:mod:`.calibration`). Like OpenVLA, it does not know where its hand starts: it takes the
start to be LIBERO's home pose and tracks the hand by the motion it feels
(:mod:`.odometry`).
"""

from __future__ import annotations

import zlib
from collections import deque
from collections.abc import Mapping
from typing import Any

import numpy as np

from vlascope_gym.agents.action_tokens import env_action
from vlascope_gym.agents.base import AgentStep
from vlascope_gym.agents.scripted import prior
from vlascope_gym.agents.scripted.calibration import CameraEstimate, calibrate
from vlascope_gym.agents.scripted.encoders import ImageEncoder, TextEncoder
from vlascope_gym.agents.scripted.grounding import choose_target
from vlascope_gym.agents.scripted.instruction import RELATIONS, Instruction, parse_instruction
from vlascope_gym.agents.scripted.motion import PHASES, MotionState, PickAndPlace
from vlascope_gym.agents.scripted.obstacles import obstacle_footprints
from vlascope_gym.agents.scripted.odometry import HandOdometry
from vlascope_gym.agents.scripted.perception import Perception, SceneEstimate
from vlascope_gym.envs.tasks import TABLE_OFFSET, TABLE_REGIONS

__all__ = ["ScriptedAgent", "REPRESENTATION_LAYOUT", "N_FEATURES"]

_OBJECTS = ("plate", "ramekin", "cookie_box", "flat_stove", "wooden_cabinet")
_MASKS = ("dark", "core", "white", "red", "wood")

REPRESENTATION_LAYOUT: tuple[tuple[str, int], ...] = (
    ("phase one-hot (motion.PHASES)", len(PHASES)),
    ("phase progress: steps in phase / 50, clipped to 1", 1),
    ("believed grip site position (.odometry), world minus the table centre (m)", 3),
    ("gripper opening: finger positions summed / 0.08", 1),
    ("believed target bowl bottom centre, world minus the table centre (m; 0 if none)", 3),
    ("believed goal centre, world minus the table centre (m; 0 if none)", 3),
    ("waypoint minus grip site (m)", 3),
    ("confidence: target, goal, instruction (parse), 1 if the target was a guess", 4),
    ("target's support one-hot (prior.SUPPORTS)", len(prior.SUPPORTS)),
    ("relation one-hot (instruction.RELATIONS)", len(RELATIONS)),
    ("bowls detected this frame / 4", 1),
    ("detected this frame: plate, ramekin, cookie box, stove, cabinet", len(_OBJECTS)),
    ("image centroid (u, v in [-1, 1]) of each of those (0 if not detected)", 2 * len(_OBJECTS)),
    ("image fraction in the dark, core, white, red and wood masks", len(_MASKS)),
    ("steps since target / goal last seen / 20 (clipped to 1), target hidden, holding", 4),
    ("policy step k / 220", 1),
)
"""The representation's first :data:`N_FEATURES` entries, in order: ``(meaning, length)``."""

N_FEATURES = sum(n for _, n in REPRESENTATION_LAYOUT)

_TABLE = np.asarray(TABLE_OFFSET, dtype=float)
_PROPRIOCEPTION = ("relative", "absolute")

VERSION = 2
"""The scripted agent's behaviour version, recorded in its :attr:`ScriptedAgent.identity`:
raised when a change makes the same episode give other commands or embeddings (2: the hand
tracked from the home pose and encoders independent of the policy seed)."""
_GATE = 0.03  # a detection farther than this from the belief is another object
_WINDOW = 6  # the belief is the mean of this many recent detections


class _Belief:
    """Where one object is: the mean of its last few accepted detections."""

    def __init__(self, position: np.ndarray, support: str, step: int):
        self.samples: deque[np.ndarray] = deque([position], maxlen=_WINDOW)
        self.support = support
        self.last_seen = step
        self.hits, self.looks = 1, 1

    @property
    def position(self) -> np.ndarray:
        return np.mean(self.samples, axis=0)

    @property
    def confidence(self) -> float:
        return self.hits / self.looks

    def observe(self, position: np.ndarray | None, step: int) -> None:
        self.looks += 1
        if position is not None:
            self.samples.append(position)
            self.last_seen = step
            self.hits += 1


class ScriptedAgent:
    """A closed-loop, RGB-driven pick-and-place policy with a VLA's interface.

    It follows the :class:`~vlascope_gym.agents.base.VLAAgent` protocol and reads only the
    observation: ``agentview_image`` (in the env's orientation), ``instruction`` and
    ``robot_state``; it never touches an env, so a camera, light, background or noise shift
    degrades its perception, a layout shift moves what it must find, a robot shift changes
    where it starts and a language shift can defeat its reading of the instruction.

    OpenVLA takes no proprioception and was trained only from LIBERO's home pose, so with
    ``proprioception="relative"`` (the default) the agent reads ``robot_state`` as
    odometry: it believes the episode starts at home and tracks the hand by the motion
    since the first frame (:class:`~.odometry.HandOdometry`). In distribution the start is
    home and nothing changes; under a robot shift every reach is off by the start's
    displacement. ``"absolute"`` reads the reported pose as it is (an agent with a VLA's
    perception but a proprioceptive policy's knowledge of its hand, which robot shifts do
    not disturb).

    On the first frame after ``reset`` it checks its camera against five landmarks it knows
    (:mod:`.calibration`) and, if they disagree, back-projects the episode through a camera
    fitted to them; ``calibration`` holds that estimate (a
    :class:`~.calibration.CameraEstimate`). Small viewpoint changes are absorbed this way;
    large ones make the fit, and so every position it perceives, wrong.

    ``command`` is the decoded command in OpenVLA's convention (OSC deltas in [-1, 1],
    gripper 1 = open, 0 = closed); ``action`` is the env action, the gripper mapped by
    ``-sign(2g - 1)``.

    ``representation`` (``d_h``) is the agent's own state at decision time: the first
    :data:`N_FEATURES` entries are the features of :data:`REPRESENTATION_LAYOUT` (what it
    perceives, where it believes the objects are, how confident it is, its phase); the
    remaining ``d_h - N_FEATURES`` are ``tanh`` of a fixed seeded random projection of
    those features (a stand-in for a network's hidden units, which mix them).

    ``initial`` (first ``act`` after ``reset`` only) is ``[image embedding, text
    embedding]`` (``2 * d_embed``) from the fixed encoders of :mod:`.encoders`.

    Determinism: the encoders and the projection are the agent's fixed "weights", drawn
    from ``encoder_seed``; the policy's ``seed`` only seeds its guesses (an instruction it
    cannot ground draws from a generator seeded with ``seed``, the instruction and the first
    frame, so the same episode gives the same steps whatever ran before it). So agents with
    different policy seeds embed the world identically, and one bundle serves them all;
    :attr:`identity` is what a bundle records of the agent it was trained on.

    Args:
        seed: seed of the guesses.
        encoder_seed: seed of the encoders and the projection (the agent's weights); a
            bundle trained on one encoder seed refuses agents with another.
        d_h: size of ``representation`` (at least :data:`N_FEATURES`).
        d_embed: size of each half of ``initial``.
        gain: proportional gain of the motion (command units per metre of error).
        proprioception: ``"relative"`` (the hand tracked from the home pose) or
            ``"absolute"`` (the reported pose).

    Example:
        >>> import gymnasium as gym, vlascope_gym
        >>> from vlascope_gym.agents import ScriptedAgent
        >>> env = gym.make("vlascope/LiberoSpatial-v0", task_id=1, camera_size=128)
        >>> agent = ScriptedAgent(seed=0)
        >>> obs, info = env.reset(seed=0, options={"init_state_id": 0}); agent.reset()
        >>> step = agent.act(obs)
        >>> step.action.shape, step.representation.shape, step.initial.shape
        ((7,), (256,), (512,))
    """

    def __init__(
        self,
        seed: int = 0,
        encoder_seed: int = 0,
        d_h: int = 256,
        d_embed: int = 256,
        gain: float = 40.0,
        proprioception: str = "relative",
    ):
        for name, value in (("seed", seed), ("encoder_seed", encoder_seed)):
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
                raise ValueError(f"{name} must be a non-negative int; got {value!r}")
        if isinstance(d_h, bool) or not isinstance(d_h, (int, np.integer)) or d_h < N_FEATURES:
            raise ValueError(
                f"d_h must be an int >= {N_FEATURES} (the representation's documented "
                f"features; see REPRESENTATION_LAYOUT); got {d_h!r}"
            )
        if proprioception not in _PROPRIOCEPTION:
            raise ValueError(
                f"proprioception must be one of {_PROPRIOCEPTION} (the hand tracked from the "
                f"home pose, or the reported pose); got {proprioception!r}"
            )
        self.seed = int(seed)
        self.encoder_seed = int(encoder_seed)
        self.gain = float(gain)
        self.proprioception = proprioception
        self.odometry = HandOdometry() if proprioception == "relative" else None
        self.d_h = int(d_h)
        self.image_encoder = ImageEncoder(d_embed, seed=self.encoder_seed)
        self.text_encoder = TextEncoder(d_embed, seed=self.encoder_seed)
        self.d_embed = self.image_encoder.dim
        self.motion = PickAndPlace(gain=gain)
        rng = np.random.default_rng([self.encoder_seed, 0x5C41])
        self._mix = rng.standard_normal((N_FEATURES, self.d_h - N_FEATURES)) / np.sqrt(
            N_FEATURES / 4
        )
        self._perception: dict[int, Perception] = {}
        self.last_step: AgentStep | None = None
        self.reset()

    @property
    def z0_dim(self) -> int:
        """Length of ``initial``: the image and the text embedding."""
        return 2 * self.d_embed

    @property
    def identity(self) -> dict:
        """What a bundle records of this agent (see :func:`~vlascope_gym.agents.base.
        agent_identity`): everything that changes its embeddings or its behaviour but the
        policy seed."""
        return {
            "name": "scripted",
            "version": VERSION,
            "config": {
                "encoder_seed": self.encoder_seed,
                "d_h": self.d_h,
                "d_embed": self.d_embed,
                "gain": self.gain,
                "proprioception": self.proprioception,
            },
        }

    def reset(self) -> None:
        """Forget the episode; call it after each ``env.reset``."""
        self.motion.reset()
        if self.odometry is not None:
            self.odometry.reset()
        self.instruction: Instruction | None = None
        self.target: _Belief | None = None
        self.goal: _Belief | None = None
        self.guessed = False
        self.scene: SceneEstimate | None = None
        self._rng: np.random.Generator | None = None
        self._target_index: int | None = None  # the target among this frame's bowls
        self.calibration: CameraEstimate | None = None
        self._view: Perception | None = None  # perception through the episode's camera
        self._k = 0
        self.last_step = None

    # ------------------------------------------------------------------ act
    def act(self, obs: Mapping[str, Any]) -> AgentStep:
        """The next step from one observation (``agentview_image``, ``robot_state``,
        ``instruction``)."""
        image, state, text = self._check_obs(obs)
        if self.odometry is not None:
            state = self.odometry(state)  # from here on, the pose the agent believes
        if self._view is None:
            size = image.shape[0]
            self.calibration = calibrate(image, state, size)
            if self.calibration.adopted:
                self._view = Perception(size, self.calibration.camera)
            else:
                self._view = self._nominal(size)
        perception = self._view
        scene = perception.perceive(image, state)
        self.scene = scene
        initial = None
        if self.instruction is None:
            self.instruction = parse_instruction(text)
            key = [self.seed, zlib.crc32(text.encode()), zlib.crc32(image.tobytes())]
            self._rng = np.random.default_rng(key)
            upright = np.ascontiguousarray(image[::-1])
            initial = np.concatenate([self.image_encoder(upright), self.text_encoder(text)])
            initial = initial.astype(np.float32)
        self._update_beliefs(scene)

        goal = None if self.goal is None else self.goal.position
        if goal is None and (self.motion.holding or self.motion.plan is None):
            goal = self._goal_prior()  # plan and carry toward where the plate usually is
        bowl = None if self.target is None else self.target.position
        obstacles = []
        if self.motion.plan is None:  # planned once, when the target is first found
            obstacles = obstacle_footprints(scene, exclude=self._target_index)
        command, motion = self.motion.step(state, bowl, goal, obstacles, goal_top=prior.PLATE_TOP)
        features = self._features(scene, state, motion, perception)
        representation = np.concatenate([features, np.tanh(features @ self._mix)])
        self._k += 1
        self.last_step = AgentStep(
            action=env_action(command),  # the gripper as -sign(2g - 1), like OpenVLA's runtime
            command=command.astype(np.float32),
            representation=representation.astype(np.float32),
            initial=initial,
        )
        return self.last_step

    # -------------------------------------------------------------- beliefs
    def _update_beliefs(self, scene: SceneEstimate) -> None:
        k = self._k
        self._target_index = None
        if self.target is None:
            choice = choose_target(self.instruction, scene, self._rng)
            # A bowl a badly fitted camera sees above its horizon cannot be reached for.
            if choice.index is not None and scene.bowls[choice.index].placed:
                bowl = scene.bowls[choice.index]
                self._target_index = choice.index
                self.target = _Belief(bowl.world, bowl.support, k)
                self.guessed = choice.how == "guess"
        elif self.motion.phase_name in ("approach", "descend"):
            belief = self.target.position
            best = None
            self._target_index = None
            for i, bowl in enumerate(scene.bowls):
                if bowl.occluded:
                    continue
                p = bowl.positions[self.target.support]
                d = float(np.linalg.norm(p[:2] - belief[:2]))
                if d < _GATE and (best is None or d < best[0]):
                    best = (d, p)
                    self._target_index = i
            self.target.observe(None if best is None else best[1], k)
        if self.motion.phase_name in ("lower", "release", "retreat"):
            return
        plate = scene.plate
        seen = plate is not None and not plate.occluded and plate.placed
        if self.goal is None:
            if seen:
                self.goal = _Belief(plate.world, "table", k)
        else:
            near = seen and np.linalg.norm(plate.world[:2] - self.goal.position[:2]) < 2 * _GATE
            self.goal.observe(plate.world if near else None, k)

    @staticmethod
    def _goal_prior() -> np.ndarray:
        """Where the plate usually is, for when it was never seen."""
        return _TABLE + [*TABLE_REGIONS["plate"].center, 0.0]

    # --------------------------------------------------------- representation
    def _features(
        self, scene: SceneEstimate, state: np.ndarray, motion: MotionState, perception
    ) -> np.ndarray:
        f = []
        phase = np.zeros(len(PHASES))
        phase[motion.phase] = 1.0
        f += [phase, [min(motion.phase_steps / 50.0, 1.0)]]
        f += [state[:3] - _TABLE, [float(np.sum(np.abs(state[6:8]))) / 0.08]]
        f.append(np.zeros(3) if self.target is None else self.target.position - _TABLE)
        f.append(np.zeros(3) if self.goal is None else self.goal.position - _TABLE)
        f.append(motion.error)
        f.append(
            [
                0.0 if self.target is None else self.target.confidence,
                0.0 if self.goal is None else self.goal.confidence,
                self.instruction.confidence,
                float(self.guessed),
            ]
        )
        support = np.zeros(len(prior.SUPPORTS))
        if self.target is not None:
            support[prior.SUPPORTS.index(self.target.support)] = 1.0
        relation = np.zeros(len(RELATIONS))
        if self.instruction.relation is not None:
            relation[RELATIONS.index(self.instruction.relation)] = 1.0
        f += [support, relation, [len(scene.bowls) / 4.0]]
        found, where = np.zeros(len(_OBJECTS)), np.zeros(2 * len(_OBJECTS))
        for i, name in enumerate(_OBJECTS):
            blob = scene.object(name)
            if blob is not None:
                found[i] = 1.0
                where[2 * i : 2 * i + 2] = np.clip(blob.uv / perception.size * 2 - 1, -1, 1)
        f += [found, where, [scene.mask_fractions[m] for m in _MASKS]]
        k = self._k
        f.append(
            [
                1.0 if self.target is None else min((k - self.target.last_seen) / 20.0, 1.0),
                1.0 if self.goal is None else min((k - self.goal.last_seen) / 20.0, 1.0),
                float(self.target is not None and k > self.target.last_seen),
                float(self.motion.holding),
            ]
        )
        f.append([k / 220.0])
        return np.concatenate([np.asarray(x, dtype=float).ravel() for x in f])

    # ------------------------------------------------------------- checking
    def _nominal(self, size: int) -> Perception:
        if size not in self._perception:
            self._perception[size] = Perception(size)
        return self._perception[size]

    @staticmethod
    def _check_obs(obs) -> tuple[np.ndarray, np.ndarray, str]:
        if not isinstance(obs, Mapping):
            raise TypeError(
                f"ScriptedAgent.act needs the env's observation dict; got {type(obs).__name__}"
            )
        missing = [k for k in ("agentview_image", "robot_state", "instruction") if k not in obs]
        if missing:
            raise ValueError(
                f"the observation lacks {missing}: ScriptedAgent reads agentview_image, "
                f"robot_state and instruction (make the env with a camera_size, not None)"
            )
        image = np.asarray(obs["agentview_image"])
        if image.ndim != 3 or image.shape[0] != image.shape[1] or image.shape[2] != 3:
            raise ValueError(
                f"agentview_image must be a square (H, H, 3) RGB image; got shape {image.shape}"
            )
        if image.dtype != np.uint8:
            raise ValueError(f"agentview_image must be uint8; got {image.dtype}")
        if image.shape[0] < 32:
            raise ValueError(
                f"agentview_image is {image.shape[0]} px; the agent's perception needs at "
                f"least 32 px (64-256 recommended)"
            )
        state = np.asarray(obs["robot_state"], dtype=float)
        if state.shape != (8,) or not np.all(np.isfinite(state)):
            raise ValueError(
                f"robot_state must be 8 finite numbers (grip site xyz, axis-angle, two finger "
                f"positions); got {obs['robot_state']!r}"
            )
        text = obs["instruction"]
        if not isinstance(text, str) or not text:
            raise ValueError(f"instruction must be a non-empty str; got {text!r}")
        return image, state, text
