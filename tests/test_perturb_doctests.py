"""The runnable examples in the perturb package's docstrings run and print what they say."""

from __future__ import annotations

import doctest
import importlib

import pytest

MODULES = [
    "vlascope_gym.perturb",
    "vlascope_gym.perturb.background",
    "vlascope_gym.perturb.base",
    "vlascope_gym.perturb.camera",
    "vlascope_gym.perturb.language",
    "vlascope_gym.perturb.layout",
    "vlascope_gym.perturb.light",
    "vlascope_gym.perturb.noise",
    "vlascope_gym.perturb.robot",
    "vlascope_gym.perturb.sampler",
]


@pytest.mark.slow
@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples(name):
    result = doctest.testmod(importlib.import_module(name), optionflags=doctest.ELLIPSIS)
    assert result.attempted > 0, f"{name} has no example"
    assert result.failed == 0
