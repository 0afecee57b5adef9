"""The shift protocol does not drift: level tables, their descriptions, the sampler's digests
and the parameters every type draws for a seed, against values recorded before the level
tables moved into the type modules (issue 16; tests/data/shift_golden.json)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import vlascope_gym  # noqa: F401
from vlascope_gym.perturb import LEVELS, ShiftSampler, level_table, make_shift
from vlascope_gym.perturb import levels as L
from vlascope_gym.taxonomy import SHIFT_TYPES

GOLDEN = json.loads((Path(__file__).parent / "data" / "shift_golden.json").read_text())
RECORDED = sorted({key.split("/")[0] for key in GOLDEN["params"]})
"""The types recorded (a type added later has no golden values and is not compared)."""


def _plain(value):
    value = dataclasses.asdict(value) if dataclasses.is_dataclass(value) else value
    return json.loads(json.dumps(value))


@pytest.mark.parametrize("name", sorted(GOLDEN["tables"]))
def test_level_tables_are_unchanged(name):
    table = getattr(L, name)
    assert {str(k): _plain(v) for k, v in table.items()} == GOLDEN["tables"][name]


def test_constants_descriptions_and_digests_are_unchanged():
    for name, value in GOLDEN["constants"].items():
        assert _plain(getattr(L, name)) == value, name
    rows = [list(row) for row in level_table() if row[0] in RECORDED]
    assert rows == GOLDEN["level_table"]
    assert ShiftSampler(range(10), seed=0).digest() == GOLDEN["digests"]["default"]
    small = ShiftSampler(range(3), id_per_task=2, ood_per_type=3, seed=5)
    assert small.digest() == GOLDEN["digests"]["small"]


def test_each_type_owns_its_table_and_the_view_is_the_same_object():
    from vlascope_gym.perturb import SHIFTS, describe

    assert tuple(SHIFTS) == SHIFT_TYPES and set(RECORDED) <= set(SHIFT_TYPES)
    for shift_type, cls in SHIFTS.items():
        assert set(cls.levels) == set(LEVELS)
        assert describe(shift_type, 3) == cls.describe(3)
    assert L.CAMERA_LEVELS is SHIFTS["camera"].levels
    with pytest.raises(AttributeError, match="NO_SUCH_TABLE"):
        _ = L.NO_SUCH_TABLE


@pytest.fixture(scope="module")
def env():
    e = gym.make("vlascope/LiberoSpatial-v0", camera_size=32)
    yield e
    e.close()


@pytest.mark.parametrize("shift", RECORDED)
def test_same_seed_and_level_give_the_recorded_parameters(env, shift):
    seed = 7
    for level in LEVELS:
        wrapper = make_shift(env, shift, level)
        try:
            _, info = wrapper.reset(seed=seed, options={"init_state_id": seed % 3})
            *_, info2 = wrapper.step(np.zeros(7, dtype=np.float32))
        finally:
            if hasattr(wrapper, "detach"):
                wrapper.detach()
        got = json.loads(
            json.dumps({"reset": info["shift"], "step": info2["shift"], "shifts": info2["shifts"]})
        )
        assert got == GOLDEN["params"][f"{shift}/{level}/{seed}"], f"{shift} level {level}"


def test_a_new_type_is_one_module_plus_its_taxonomy_entry(monkeypatch):
    import sys
    import types

    from vlascope_gym import taxonomy
    from vlascope_gym.perturb.base import ShiftWrapper
    from vlascope_gym.perturb.registry import shift_class

    monkeypatch.setattr(taxonomy, "SHIFT_TYPES", (*taxonomy.SHIFT_TYPES, "weather", "smell"))
    module = types.ModuleType("vlascope_gym.perturb.weather")

    class WeatherShift(ShiftWrapper):
        shift_type = "weather"
        levels = {lv: 0.1 * lv for lv in LEVELS}

        @classmethod
        def describe(cls, level):
            return f"rain {cls.levels[level]:g} mm/min"

    WeatherShift.__module__ = module.__name__
    module.WeatherShift = WeatherShift
    monkeypatch.setitem(sys.modules, module.__name__, module)
    assert shift_class("weather") is WeatherShift
    assert L.describe("weather", 2) == "rain 0.2 mm/min"
    with pytest.raises(ImportError, match=r"no module vlascope_gym\.perturb\.smell"):
        shift_class("smell")
    with pytest.raises(ValueError, match="unknown shift type 'fog'"):
        shift_class("fog")
