"""A Gymnasium adapter over robosuite environments: the one concept every scene shares.

:class:`RobosuiteGymEnv` turns a robosuite manipulation env into a Gymnasium env with the
project's observation and action contract (``DESIGN.md``, *envs*), runs the settling actions,
counts the action budget, validates actions before they reach the simulator, renders, and runs
the scene hooks of :mod:`vlascope_gym.envs.hooks`. The built-in LIBERO-Spatial scene
(:class:`~vlascope_gym.envs.libero_spatial.LiberoSpatialEnv`) builds on it, and so can any
robosuite task (:meth:`RobosuiteGymEnv.from_suite`, e.g. ``"Lift"``), so the shift wrappers
work on both.

Image orientation: observation images are exactly what LIBERO's ``OffScreenRenderEnv``
returns, i.e. robosuite's ``"opengl"`` image convention: MuJoCo's framebuffer rows bottom to top,
so the picture is upside down (flipped vertically, not mirrored left-right). OpenVLA's LIBERO
preprocessing (``img[::-1, ::-1]``) therefore serves both envs unchanged. ``render()`` returns
the upright picture (``obs_image[::-1]``).
"""

from __future__ import annotations

import string
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.error import ResetNeeded
from robosuite.utils import transform_utils

from vlascope_gym.envs.hooks import SceneHookHost
from vlascope_gym.envs.rendering import render_in_own_context

__all__ = [
    "RobosuiteGymEnv",
    "SETTLE_ACTION",
    "INSTRUCTION_CHARSET",
    "ACTION_SPACE",
    "check_action",
    "check_render_args",
    "observation_space",
]

SETTLE_ACTION = np.array([0, 0, 0, 0, 0, 0, -1], dtype=np.float64)
"""What ``reset`` executes ``settle_steps`` times: hold still, gripper open."""

INSTRUCTION_CHARSET = frozenset(string.printable)
"""Characters an instruction may contain (printable ASCII, so rephrasings fit)."""

MAX_INSTRUCTION_LENGTH = 512


ACTION_SPACE = spaces.Box(-1.0, 1.0, (7,), np.float32)
"""OSC_POSE deltas ``[dx, dy, dz, drx, dry, drz]`` and the gripper (-1 open, +1 close)."""


def observation_space(camera_size: int | None, wrist_image: bool) -> spaces.Dict:
    """The scene envs' observation space (no images when ``camera_size`` is None)."""
    obs_spaces: dict[str, spaces.Space] = {}
    if camera_size is not None:
        img = spaces.Box(0, 255, (camera_size, camera_size, 3), np.uint8)
        obs_spaces["agentview_image"] = img
        if wrist_image:
            obs_spaces["wrist_image"] = img
    obs_spaces["robot_state"] = spaces.Box(-np.inf, np.inf, (8,), np.float32)
    obs_spaces["instruction"] = spaces.Text(
        max_length=MAX_INSTRUCTION_LENGTH, min_length=1, charset=INSTRUCTION_CHARSET
    )
    return spaces.Dict(obs_spaces)


def check_render_args(
    camera_size: int | None, wrist_image: bool, render_mode: str | None, settle_steps, max_steps
) -> None:
    """Validate the adapter's arguments (before anything expensive is built)."""
    if camera_size is not None and (
        isinstance(camera_size, bool)
        or not isinstance(camera_size, (int, np.integer))
        or not 8 <= camera_size <= 2048
    ):
        raise ValueError(
            f"camera_size must be an int in 8..2048 (square images of that many pixels) or None "
            f"for no images; got {camera_size!r}"
        )
    if not isinstance(wrist_image, bool):
        raise ValueError(f"wrist_image must be True or False; got {wrist_image!r}")
    if wrist_image and camera_size is None:
        raise ValueError("wrist_image=True needs a camera_size (images are off with None)")
    if render_mode not in RobosuiteGymEnv.metadata["render_modes"] and render_mode is not None:
        raise ValueError(
            f"render_mode must be None or one of {RobosuiteGymEnv.metadata['render_modes']}; "
            f"got {render_mode!r}"
        )
    for name, value, low in (("settle_steps", settle_steps, 0), ("max_steps", max_steps, 1)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
            raise ValueError(f"{name} must be an int >= {low}; got {value!r}")


def check_action(action) -> np.ndarray:
    """The action as a float64 ``(7,)`` array clipped to [-1, 1]; a ValueError names what is
    wrong with a wrong shape, a non-numeric or a non-finite action."""
    try:
        a = np.asarray(action, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise ValueError(
            f"action must be 7 numbers [dx, dy, dz, drx, dry, drz, gripper]; got {action!r}"
        ) from err
    if a.shape != (7,):
        raise ValueError(
            f"action must have shape (7,) = [dx, dy, dz, drx, dry, drz, gripper]; "
            f"got shape {a.shape}"
        )
    bad = np.flatnonzero(~np.isfinite(a))
    if bad.size:
        raise ValueError(
            f"action has non-finite entries at index {bad.tolist()}: {a.tolist()}; "
            f"every entry must be a finite number in [-1, 1]"
        )
    return np.clip(a, -1.0, 1.0)


class RobosuiteGymEnv(SceneHookHost, gym.Env):
    """A robosuite env as a Gymnasium env with the project's contract.

    Observation: ``Dict(agentview_image=Box(uint8, (H, W, 3)), robot_state=Box(float32, (8,)),
    instruction=Text)``, plus ``wrist_image`` when asked for; no images when ``camera_size`` is
    None. ``robot_state`` is LIBERO's proprioception as OpenVLA-style policies read it: the grip
    site's position (3, world frame), its orientation as an axis-angle vector (3) and the two
    finger joint positions (2). Action: ``Box(-1, 1, (7,))``, OSC_POSE deltas and the gripper
    (-1 open, +1 close); entries outside [-1, 1] are clipped (robosuite's controller would clip
    them too), non-finite entries or a wrong shape raise a ValueError before the simulator is
    touched.

    ``reset`` runs the scene's own reset, the scene hooks' ``after_placement``, ``settle_steps``
    settling actions, the hooks' ``before_observation``, then renders the first observation.
    An episode ends with ``terminated=True`` (reward 1) on success, or ``truncated=True`` after
    ``max_steps`` actions; ``info`` always has ``task_id``, ``instruction``, ``success`` and
    ``step`` (actions executed since reset, settling excluded).

    For wrappers: ``sim`` is the robosuite ``MjSim`` (valid for the env's lifetime: the model is
    built once, never reloaded), ``suite_env`` the robosuite env, ``camera_name`` the observed
    camera, ``add_scene_hook`` / ``remove_scene_hook`` register hooks.

    Example:
        >>> from vlascope_gym.envs import RobosuiteGymEnv
        >>> env = RobosuiteGymEnv.from_suite("Lift", instruction="lift the red cube",
        ...                                  camera_size=64)
        >>> obs, info = env.reset(seed=0)
        >>> obs["agentview_image"].shape, obs["robot_state"].shape
        ((64, 64, 3), (8,))
        >>> obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        >>> info["step"]
        1
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 20}
    reset_options: ClassVar[tuple[str, ...]] = ()
    """The keys ``reset(options=...)`` accepts."""

    def __init__(
        self,
        suite_env,
        *,
        instruction: str,
        task_id: int = 0,
        camera_size: int | None = 256,
        wrist_image: bool = False,
        settle_steps: int = 10,
        max_steps: int = 220,
        render_mode: str | None = None,
        camera_name: str = "agentview",
        wrist_camera_name: str = "robot0_eye_in_hand",
    ):
        check_render_args(camera_size, wrist_image, render_mode, settle_steps, max_steps)
        self._check_instruction(instruction)
        # Its render contexts must draw and free in their own GL context, not another env's.
        render_in_own_context()
        if getattr(suite_env, "hard_reset", False):
            raise ValueError(
                "the robosuite env must be built with hard_reset=False: a hard reset rebuilds "
                "the simulation, and every sim handle a wrapper holds would go stale"
            )
        self.suite_env = suite_env
        self.task_id = int(task_id)
        self.instruction = instruction
        self.camera_size = None if camera_size is None else int(camera_size)
        self.wrist_image = wrist_image
        self.settle_steps = int(settle_steps)
        self.max_steps = int(max_steps)
        self.render_mode = render_mode
        cameras = [suite_env.sim.model.camera_id2name(i) for i in range(suite_env.sim.model.ncam)]
        for name in (camera_name, wrist_camera_name if wrist_image else None):
            if name is not None and name not in cameras:
                raise ValueError(f"camera {name!r} is not in the model; its cameras are {cameras}")
        self.camera_name = camera_name
        self.wrist_camera_name = wrist_camera_name

        robot = suite_env.robots[0]
        self._eef_site = robot.eef_site_id["right"]
        self._gripper_qpos_idx = np.asarray(robot._ref_gripper_joint_pos_indexes["right"])
        low, high = suite_env.action_spec
        if len(low) != 7:
            raise ValueError(
                f"the robosuite env takes {len(low)}-D actions; this adapter needs one arm with "
                f"OSC_POSE (6) and a gripper (1)"
            )

        self.observation_space = observation_space(self.camera_size, wrist_image)
        self.action_space = ACTION_SPACE

        self._step = 0
        self._episode_over = True  # no episode until reset()
        self._needs_first_reset = True
        self._last_frame: np.ndarray | None = None

    # ------------------------------------------------------------ factories
    @classmethod
    def from_suite(
        cls,
        env_name: str,
        *,
        instruction: str,
        robots: str = "Panda",
        visual_quality: str = "fast",
        **kwargs,
    ) -> RobosuiteGymEnv:
        """Adapt one of robosuite's own tasks (``"Lift"``, ``"Stack"``, ...).

        The robosuite env gets LIBERO's controller (OSC_POSE, kp 150, 20 Hz), no robosuite
        observables or rendering of its own, and ``hard_reset=False``. ``visual_quality`` is as
        for the built-in scene: ``"fast"`` (default) draws low-poly copies of the heavy visual
        meshes (:mod:`vlascope_gym.envs.meshes`; same physics), ``"full"`` robosuite's own.
        ``kwargs`` go to this class (``camera_size``, ``wrist_image``, ``settle_steps``,
        ``max_steps``, ``render_mode``, ``task_id``).
        """
        import robosuite

        from vlascope_gym.envs.meshes import check_visual_quality
        from vlascope_gym.envs.rendering import scene_xml
        from vlascope_gym.envs.scene import suite_options

        check_visual_quality(visual_quality)
        check_render_args(
            kwargs.get("camera_size", 256),
            kwargs.get("wrist_image", False),
            kwargs.get("render_mode"),
            kwargs.get("settle_steps", 10),
            kwargs.get("max_steps", 220),
        )
        if env_name not in robosuite.ALL_ENVIRONMENTS:
            raise ValueError(
                f"unknown robosuite env {env_name!r}; "
                f"choose from {sorted(robosuite.ALL_ENVIRONMENTS)}"
            )
        suite_env = robosuite.make(
            env_name,
            robots=robots,
            has_offscreen_renderer=False,
            use_object_obs=False,
            **suite_options(),
        )
        # robosuite compiles the model and creates its render context while it builds the env;
        # the render settings and the low-poly meshes must be in the model before that
        # context exists, so the env is rebuilt once from its own document, processed.
        size = kwargs.get("camera_size") or 256
        suite_env.set_xml_processor(lambda xml: scene_xml(xml, visual_quality, size))
        suite_env.has_offscreen_renderer = kwargs.get("camera_size", 256) is not None
        suite_env.reset_from_xml_string(suite_env.model.get_xml())
        for observable in suite_env._observables.values():
            observable.set_enabled(False)
            observable.set_active(False)
        return cls(suite_env, instruction=instruction, **kwargs)

    # ----------------------------------------------------------- properties
    @property
    def sim(self):
        """The robosuite ``MjSim``: ``sim.model`` / ``sim.data`` stay valid across resets."""
        return self.suite_env.sim

    @property
    def step_count(self) -> int:
        """Actions executed since the last reset (settling excluded)."""
        return self._step

    @property
    def eef_pos(self) -> np.ndarray:
        """World position of the grip site (between the finger pads)."""
        return self.sim.data.site_xpos[self._eef_site].copy()

    @property
    def eef_rotation(self) -> np.ndarray:
        """World rotation matrix of the grip site (its x axis is the fingers' closing axis)."""
        return self.sim.data.site_xmat[self._eef_site].reshape(3, 3).copy()

    @property
    def robot_base_pos(self) -> np.ndarray:
        """World position of the robot's base."""
        body = self.sim.model.body_name2id(self.suite_env.robots[0].robot_model.root_body)
        return self.sim.data.body_xpos[body].copy()

    @property
    def gripper_qpos(self) -> np.ndarray:
        """The two finger joint positions (about +-0.04 open, 0 closed)."""
        return self.sim.data.qpos[self._gripper_qpos_idx].copy()

    # ---------------------------------------------------------------- reset
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        options = self._check_options(options)
        self._episode_over = True  # stays so if anything below raises
        self._reset_scene(options)
        self.sim.forward()
        for hook in self.scene_hooks:
            hook.after_placement(self)
        self.sim.forward()
        for _ in range(self.settle_steps):
            self.suite_env.step(SETTLE_ACTION)
        for hook in self.scene_hooks:
            hook.before_observation(self)
        self.sim.forward()
        self._step = 0
        self._episode_over = False
        self._needs_first_reset = False
        return self._observe(), self._info(success=self._is_success())

    def _check_options(self, options: dict[str, Any] | None) -> dict[str, Any]:
        if options is None:
            return {}
        if not isinstance(options, dict):
            raise ValueError(f"options must be a dict or None; got {type(options).__name__}")
        unknown = sorted(set(options) - set(self.reset_options))
        if unknown:
            accepted = list(self.reset_options) or "none"
            raise ValueError(f"unknown reset option(s) {unknown}; this env accepts {accepted}")
        return options

    def _reset_scene(self, options: dict[str, Any]) -> None:
        """Reset the robosuite env and place its objects.

        The default reseeds robosuite's own generator (which its placement samplers share) from
        this env's seeded ``np_random`` and lets robosuite place the objects.
        """
        rng = getattr(self.suite_env, "rng", None)
        if isinstance(rng, np.random.Generator):
            seed = int(self.np_random.integers(2**63))
            rng.bit_generator.state = np.random.PCG64(seed).state
        self.suite_env.reset()

    # ----------------------------------------------------------------- step
    def step(self, action):
        if self._needs_first_reset:
            raise ResetNeeded("step() called before reset(); call env.reset() first")
        if self._episode_over:
            raise ResetNeeded(
                "step() called after the episode ended (terminated or truncated, or a reset "
                "that raised); call env.reset() to start a new one"
            )
        action = check_action(action)
        self.suite_env.step(action)
        self._step += 1
        success = self._is_success()
        truncated = not success and self._step >= self.max_steps
        self._episode_over = success or truncated
        reward = 1.0 if success else 0.0
        return self._observe(), reward, success, truncated, self._info(success)

    # ------------------------------------------------------------- success
    def _is_success(self) -> bool:
        return bool(self.suite_env._check_success())

    def _info(self, success: bool) -> dict[str, Any]:
        return {
            "task_id": self.task_id,
            "instruction": self.instruction,
            "success": bool(success),
            "step": self._step,
        }

    @staticmethod
    def _check_instruction(instruction: str) -> None:
        if not isinstance(instruction, str) or not instruction:
            raise ValueError(f"instruction must be a non-empty str; got {instruction!r}")
        bad = sorted(set(instruction) - INSTRUCTION_CHARSET)
        if bad or len(instruction) > MAX_INSTRUCTION_LENGTH:
            raise ValueError(
                f"instruction must be printable ASCII of at most {MAX_INSTRUCTION_LENGTH} "
                f"characters; got {len(instruction)} characters" + (f", with {bad}" if bad else "")
            )

    # ------------------------------------------------------------ rendering
    def _ensure_renderer(self) -> None:
        if self.sim._render_context_offscreen is None:
            from robosuite.utils.binding_utils import MjRenderContextOffscreen

            # The model's render settings (buffer size, multisampling, shadow map) were
            # set before it was compiled (vlascope_gym.envs.rendering).
            context = MjRenderContextOffscreen(
                self.sim, device_id=self.suite_env.render_gpu_device_id
            )
            # As robosuite sets up its own renderer: visual meshes only, no collision shapes.
            context.vopt.geomgroup[0] = 0
            context.vopt.geomgroup[1] = 1

    def render_camera(self, camera_name: str, size: int) -> np.ndarray:
        """Render ``camera_name`` at ``size`` x ``size`` in LIBERO's (upside-down) orientation."""
        self._ensure_renderer()
        return self.sim.render(width=size, height=size, camera_name=camera_name)

    def _observe(self) -> dict[str, Any]:
        obs: dict[str, Any] = {}
        self._last_frame = None
        if self.camera_size is not None:
            self._last_frame = self.render_camera(self.camera_name, self.camera_size)
            obs["agentview_image"] = self._last_frame
            if self.wrist_image:
                obs["wrist_image"] = self.render_camera(self.wrist_camera_name, self.camera_size)
        obs["robot_state"] = self._robot_state()
        obs["instruction"] = self.instruction
        return obs

    def _robot_state(self) -> np.ndarray:
        quat_xyzw = transform_utils.mat2quat(self.eef_rotation)
        axis_angle = transform_utils.quat2axisangle(quat_xyzw)
        return np.concatenate([self.eef_pos, axis_angle, self.gripper_qpos]).astype(np.float32)

    def render(self) -> np.ndarray | None:
        """The ``agentview`` camera, upright, at ``camera_size`` (256 when images are off)."""
        if self.render_mode is None:
            gym.logger.warn(
                "render() called with render_mode=None; pass render_mode='rgb_array' to the "
                "constructor (gym.make(..., render_mode='rgb_array'))"
            )
            return None
        if self._needs_first_reset:
            raise ResetNeeded("render() called before reset(); call env.reset() first")
        frame = self._last_frame
        if frame is None:
            frame = self.render_camera(self.camera_name, self.camera_size or 256)
        return np.ascontiguousarray(frame[::-1])

    def close(self) -> None:
        suite_env = getattr(self, "suite_env", None)
        if suite_env is not None:
            suite_env.close()
            self.suite_env = None
