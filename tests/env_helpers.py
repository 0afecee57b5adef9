"""Small Gymnasium helpers the tests share."""

from __future__ import annotations

import gymnasium as gym


class CountSteps(gym.Wrapper):
    """Counts the ``step`` calls that reach the wrapped env: a refused step must not move it."""

    def __init__(self, env):
        super().__init__(env)
        self.steps = 0

    def step(self, action):
        self.steps += 1
        return self.env.step(action)


def robosuite_camera_env(task: str, size: int, **kwargs):
    """robosuite's own ``task`` with a Panda and an agentview camera observation of ``size``
    px, unwrapped (as ``robosuite.make`` returns it)."""
    import robosuite

    return robosuite.make(
        task,
        robots="Panda",
        has_renderer=False,
        has_offscreen_renderer=True,
        use_camera_obs=True,
        camera_names="agentview",
        camera_heights=size,
        camera_widths=size,
        **kwargs,
    )
