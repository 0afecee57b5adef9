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
