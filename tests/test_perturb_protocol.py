"""Camera pose math, level tables, make_shift's validation and the sampling protocol."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vlascope_gym.perturb import SHIFT_TYPES, ShiftSampler, make_shift
from vlascope_gym.perturb.camera import draw_camera_change, shift_camera_pose
from vlascope_gym.perturb.levels import (
    CAMERA_LEVELS,
    LEVELS,
    check_level,
    level_table,
    level_table_markdown,
)

POS = np.array([0.6586, 0.0, 1.6104])  # LIBERO's agentview
QUAT = np.array([0.6380, 0.3048, 0.3048, 0.6380])
CENTER = np.array([0.0, 0.0, 0.8])


def _matrix(wxyz):
    w, x, y, z = wxyz
    return Rotation.from_quat([x, y, z, w]).as_matrix()


def _view(quat):
    return -_matrix(quat)[:, 2]  # MuJoCo cameras look along their -z axis


def test_no_change_is_the_identity():
    pos, quat = shift_camera_pose(POS, QUAT)
    assert np.allclose(pos, POS)
    assert np.allclose(quat, QUAT / np.linalg.norm(QUAT), atol=1e-9)


def test_azimuth_rotates_about_world_z_through_the_origin():
    pos, quat = shift_camera_pose(POS, QUAT, azimuth_deg=90)
    assert np.allclose(pos, [0.0, 0.6586, 1.6104])
    assert np.allclose(_view(quat), Rotation.from_euler("z", 90, degrees=True).apply(_view(QUAT)))


def test_elevation_raises_the_camera_on_its_sphere_about_the_centre():
    pos, quat = shift_camera_pose(POS, QUAT, elevation_deg=15)
    assert pos[2] > POS[2] and pos[0] < POS[0]
    assert np.linalg.norm(pos - CENTER) == pytest.approx(np.linalg.norm(POS - CENTER))
    # The orientation turns with the position: the angle between the view ray and the ray
    # to the centre is unchanged.
    before = np.dot(_view(QUAT), (CENTER - POS) / np.linalg.norm(CENTER - POS))
    after = np.dot(_view(quat), (CENTER - pos) / np.linalg.norm(CENTER - pos))
    assert after == pytest.approx(before)


def test_distance_scales_from_the_centre_and_keeps_the_orientation():
    pos, quat = shift_camera_pose(POS, QUAT, distance_scale=2.0)
    assert np.allclose(pos - CENTER, 2.0 * (POS - CENTER))
    assert np.allclose(_matrix(quat), _matrix(QUAT), atol=1e-9)


def test_tilt_turns_only_the_orientation():
    pos, quat = shift_camera_pose(POS, QUAT, tilt_z_deg=10, tilt_y_deg=-6)
    assert np.allclose(pos, POS)
    expected = (
        Rotation.from_euler("y", -6, degrees=True)
        * Rotation.from_euler("z", 10, degrees=True)
        * Rotation.from_matrix(_matrix(QUAT))
    )
    assert np.allclose(_matrix(quat), expected.as_matrix())


def test_order_is_elevation_then_azimuth():
    pos, _ = shift_camera_pose(POS, QUAT, elevation_deg=15, azimuth_deg=40)
    raised, _ = shift_camera_pose(POS, QUAT, elevation_deg=15)
    expected, _ = shift_camera_pose(raised, QUAT, azimuth_deg=40)
    assert np.allclose(pos, expected)
    swapped = Rotation.from_euler("y", -15, degrees=True).apply(
        Rotation.from_euler("z", 40, degrees=True).apply(POS) - CENTER
    )
    assert not np.allclose(pos, swapped + CENTER)


@pytest.mark.parametrize("level", LEVELS)
def test_camera_draws_stay_in_the_level(level):
    spec = CAMERA_LEVELS[level]
    rng = np.random.default_rng(level)
    for _ in range(40):
        c = draw_camera_change(level, rng)
        if c["mode"] in ("azimuth", "elevation"):
            assert spec.azimuth_deg[0] <= abs(c["azimuth_deg"]) <= spec.azimuth_deg[1]
            assert c["elevation_deg"] == (15.0 if c["mode"] == "elevation" else 0.0)
        elif c["mode"] == "distance":
            assert spec.distance_scale[0] <= c["distance_scale"] <= spec.distance_scale[1]
        else:
            assert abs(c["tilt_z_deg"]) == abs(c["tilt_y_deg"]) == 2.0 * level


def test_level_tables():
    assert CAMERA_LEVELS[1].azimuth_deg[0] == 11 and CAMERA_LEVELS[5].azimuth_deg[1] == 75
    assert CAMERA_LEVELS[5].distance_scale[1] == 2.0 and CAMERA_LEVELS[5].tilt_deg == 10
    rows = level_table()
    assert [(t, lv) for t, lv, _ in rows] == [(t, lv) for t in SHIFT_TYPES for lv in LEVELS]
    table = level_table_markdown()
    assert all(line.count("|") == 4 for line in table.strip().splitlines())


@pytest.mark.parametrize("bad", [0, 6, 2.0, True, "3", None])
def test_bad_levels(bad):
    with pytest.raises(ValueError, match="1, 2, 3, 4, 5"):
        check_level(bad)


def test_make_shift_validates_before_touching_the_env():
    with pytest.raises(ValueError, match="background, camera, language"):
        make_shift(object(), "blur", 2)
    with pytest.raises(ValueError, match="1, 2, 3, 4, 5"):
        make_shift(object(), "camera", 7)
    with pytest.raises(ValueError, match="needs a level"):
        make_shift(object(), "camera")
    with pytest.raises(ValueError, match="takes no level"):
        make_shift(object(), "id", 2)


# ------------------------------------------------------------------------------ sampler


def test_the_paper_protocol():
    protocol = ShiftSampler(range(10), id_per_task=50, ood_per_type=20, seed=0)
    assert len(protocol) == 1900
    counts = protocol.counts()
    assert counts["id"] == 500 and all(counts[t] == 200 for t in SHIFT_TYPES)
    for task in range(10):
        specs = [s for s in protocol if s.task_id == task]
        assert sorted(s.init_state_id for s in specs if s.type == "id") == list(range(50))
        for shift in SHIFT_TYPES:
            levels = [s.level for s in specs if s.type == shift]
            assert sorted(levels) == sorted(list(LEVELS) * 4)
    assert len({s.seed for s in protocol}) == len(protocol)
    assert all(s.level is None for s in protocol if s.type == "id")


def test_the_protocol_is_the_same_everywhere():
    # The digest is of this exact list: it changes if any task, state, level or seed does.
    protocol = ShiftSampler(range(10), id_per_task=50, ood_per_type=20, seed=0)
    assert protocol.digest() == "ff1de8cd409654de581b8f63c236f51f0f5702b319a021efa230bc63b761a372"
    assert ShiftSampler(range(10), seed=0).specs == protocol.specs
    assert ShiftSampler(range(10), seed=1).digest() != protocol.digest()


def test_uneven_counts_spread_levels_evenly():
    protocol = ShiftSampler([3], id_per_task=2, ood_per_type=7, seed=5)
    levels = [s.level for s in protocol if s.type == "noise"]
    assert len(levels) == 7 and len(set(levels)) == 5
    assert max(levels.count(lv) for lv in LEVELS) == 2


def test_specs_feed_reset_and_serialise():
    spec = ShiftSampler([0], id_per_task=1, ood_per_type=1, seed=0)[3]
    kwargs = spec.reset_kwargs()
    assert kwargs == {"seed": spec.seed, "options": {"init_state_id": spec.init_state_id}}
    assert json.loads(json.dumps(spec.to_dict())) == spec.to_dict()


def test_task_specs_and_types():
    from vlascope_gym.envs.tasks import LIBERO_SPATIAL_TASKS

    protocol = ShiftSampler(
        LIBERO_SPATIAL_TASKS[:2], id_per_task=1, ood_per_type=2, types=("camera",)
    )
    assert [s.type for s in protocol] == ["id", "camera", "camera"] * 2


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"tasks": []}, "non-empty"),
        ({"tasks": [1, 1]}, "distinct"),
        ({"tasks": ["a"]}, "task ids"),
        ({"tasks": [0], "id_per_task": -1}, "id_per_task"),
        ({"tasks": [0], "seed": -3}, "seed"),
        ({"tasks": [0], "types": ("fog",)}, "shift types"),
    ],
)
def test_sampler_rejects_bad_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        ShiftSampler(**kwargs)
