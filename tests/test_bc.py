"""Demonstrations (`vlascope demos`) and behaviour cloning (`vlascope bc`, `train_bc`).

Real parts throughout: the oracle records demonstrations on the built-in scene (64 px to
keep the test short) into a real store, TinyVLA trains on them with torch, and the
checkpoint is loaded back through ``OpenVLAAgent.from_pretrained``.
"""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
import torch
from PIL import Image

os.environ.setdefault("MUJOCO_GL", "egl")

from vlascope_gym.agents.action_tokens import (  # noqa: E402
    action_stats,
    dataset_statistics,
    normalize,
    unnormalize,
)
from vlascope_gym.agents.openvla_preprocessing import (  # noqa: E402
    center_crop,
    crop_and_resize,
    random_crop,
)
from vlascope_gym.cli import main  # noqa: E402
from vlascope_gym.runs.demos import DemoProtocol, demo_summary  # noqa: E402


@pytest.fixture(scope="module")
def demo_store(tmp_path_factory):
    out = tmp_path_factory.mktemp("demos") / "store"
    argv = ["demos", "--tasks", "0", "--init-states", "0-1", "--camera-size", "64"]
    assert main([*argv, "--gain", "15", "--out", str(out)]) == 0
    return out


@pytest.fixture(scope="module")
def demo_set(demo_store):
    from vlascope_gym.agents.tinyvla.tokenizer import build_tokenizer
    from vlascope_gym.training import load_demo_set

    return load_demo_set(demo_store, build_tokenizer(), progress=False)


SMALL = {
    "hidden_size": 32,
    "num_layers": 1,
    "num_heads": 2,
    "vision_dim": 16,
    "patch_size": 56,
    "batch_size": 8,
    "warmup_steps": 2,
    "lr": 3e-3,
    "val_init_states": (1,),
}


# --------------------------------------------------------------------------- demos
def test_demo_protocol_lists_one_episode_per_task_and_state():
    p = DemoProtocol([0, 3], init_states=[4, 5, 6], seed=7)
    assert [(s.task_id, s.init_state_id, s.type) for s in p][:4] == [
        (0, 4, "id"),
        (0, 5, "id"),
        (0, 6, "id"),
        (3, 4, "id"),
    ]
    # The reset seed of (task, state) does not depend on which other states are listed.
    q = DemoProtocol([3], init_states=[5], seed=7)
    assert q[0].seed == p[4].seed
    assert DemoProtocol([0], [1], seed=8)[0].seed != DemoProtocol([0], [1], seed=7)[0].seed


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"tasks": [0], "init_states": [50]}, "init_states must be in 0..49"),
        ({"tasks": [0], "init_states": [1, 1]}, "distinct"),
        ({"tasks": [0], "init_states": [1.5]}, "must be ints"),
        ({"tasks": [0], "init_states": [1], "seed": -1}, "seed must be an int >= 0"),
    ],
)
def test_demo_protocol_rejects_bad_input(kwargs, message):
    with pytest.raises(ValueError, match=message):
        DemoProtocol(**kwargs)


def test_demos_command_records_successes_with_frames(demo_store, capsys):
    from vlascope_gym.data.dataset import RolloutDataset

    ds = RolloutDataset(demo_store)
    assert len(ds) == 2 and ds.successes.all()
    assert ds.manifest.agent == {"name": "oracle", "version": 2, "config": {"gain": 15.0}}
    assert ds.manifest.shifts["protocol"] == "DemoProtocol"
    assert ds.manifest.frames["jpeg_quality"] == 95
    frames = ds.frames(0)
    assert frames.shape == (ds.lengths[0] + 1, 64, 64, 3)
    commands = ds[0].commands
    assert set(np.unique(commands[:, 6])) <= {0.0, 1.0}  # OpenVLA's gripper: 1 = open
    summary = demo_summary(demo_store)
    assert summary.kept == {0: 2} and summary.dropped == {}
    # Resuming records nothing new.
    argv = ["demos", "--tasks", "0", "--init-states", "0-1", "--camera-size", "64"]
    capsys.readouterr()
    assert main([*argv, "--gain", "15", "--out", str(demo_store)]) == 0
    assert "2 already stored, 0 recorded now" in capsys.readouterr().out
    # Another gain is another oracle: refused, the store untouched.
    assert main([*argv, "--out", str(demo_store)]) == 2
    assert "agent" in capsys.readouterr().out
    assert len(RolloutDataset(demo_store)) == 2
    # More initial states join the same store (the state list is not part of its identity).
    more = ["demos", "--tasks", "0", "--init-states", "0-2", "--camera-size", "64", "--limit", "0"]
    more += ["--gain", "15"]
    assert main([*more, "--out", str(demo_store)]) == 1  # incomplete: state 2 not recorded
    assert "incomplete" in capsys.readouterr().out


@pytest.mark.parametrize("gain", ["0", "-3", "nan", "inf", "1e6", "fast"])
def test_demos_command_rejects_an_absurd_gain(gain, tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["demos", "--gain", gain, "--out", str(tmp_path / "d")])
    assert exit_info.value.code == 2
    assert "--gain must be a number above 0 and at most 1000" in capsys.readouterr().err
    assert not (tmp_path / "d").exists()


def test_oracle_gain_is_refused_for_another_agent(tmp_path):
    from vlascope_gym.runs.collection import CollectConfig

    with pytest.raises(ValueError, match="oracle_gain is for the oracle agent, not 'scripted'"):
        CollectConfig(out=str(tmp_path), agent="scripted", oracle_gain=15.0)


def test_demos_command_rejects_per_task_beyond_the_states(tmp_path, capsys):
    argv = ["demos", "--init-states", "0-3", "--per-task", "5", "--out", str(tmp_path / "d")]
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    assert exit_info.value.code == 2
    assert "--per-task 5: must be 1..4" in capsys.readouterr().err
    assert not (tmp_path / "d").exists()


# ------------------------------------------------------------------ preprocessing
def test_random_crop_is_the_center_crop_moved():
    rng = np.random.default_rng(0)
    image = rng.integers(0, 256, (224, 224, 3), dtype=np.uint8)
    assert np.array_equal(crop_and_resize(image, 0.9, (0.5, 0.5)), center_crop(image))
    a = random_crop(image, np.random.default_rng(3))
    assert np.array_equal(a, random_crop(image, np.random.default_rng(3)))
    assert not np.array_equal(a, center_crop(image))
    # The corners: the box touches the image's edges, never beyond.
    top_left = crop_and_resize(image, 0.9, (0.0, 0.0))
    assert np.array_equal(top_left[0, 0], image[0, 0])
    bottom_right = crop_and_resize(image, 0.9, (1.0, 1.0))
    assert np.array_equal(bottom_right[-1, -1], image[-1, -1])
    with pytest.raises(ValueError, match="two fractions in"):
        crop_and_resize(image, 0.9, (1.5, 0.0))


def test_normalize_pixels_is_the_processor():
    from vlascope_gym.agents.tinyvla.processing import TinyVLAImageProcessor
    from vlascope_gym.training.bc import normalize_pixels

    crops = np.random.default_rng(1).integers(0, 256, (3, 224, 224, 3), dtype=np.uint8)
    processor = TinyVLAImageProcessor(224)
    expected = processor([Image.fromarray(c) for c in crops], return_tensors="pt")
    assert torch.equal(normalize_pixels(crops, processor), expected["pixel_values"])


def test_dataset_statistics_are_openvlas():
    rng = np.random.default_rng(0)
    trajs = [np.c_[rng.normal(size=(50, 6)), rng.integers(0, 2, (50, 1))] for _ in range(3)]
    stats = dataset_statistics(trajs)
    allsteps = np.concatenate(trajs)
    assert np.allclose(stats["action"]["q01"], np.quantile(allsteps, 0.01, axis=0))
    assert np.allclose(stats["action"]["q99"], np.quantile(allsteps, 0.99, axis=0))
    assert stats["action"]["mask"] == [True] * 6 + [False]
    assert (stats["num_transitions"], stats["num_trajectories"]) == (150, 3)
    arrays = action_stats({"k": stats}, "k")
    inside = np.clip(allsteps, arrays["q01"], arrays["q99"])
    assert np.allclose(unnormalize(normalize(inside, arrays), arrays), inside, atol=1e-6)
    assert np.array_equal(normalize(allsteps, arrays)[:, 6], allsteps[:, 6])  # gripper as is
    with pytest.raises(ValueError, match=r"non-empty \(T, 7\)"):
        dataset_statistics([np.zeros((4, 6))])
    with pytest.raises(ValueError, match="non-finite"):
        dataset_statistics([np.full((4, 7), np.nan)])


# ------------------------------------------------------------------------ training
def test_demo_set_pairs_each_command_with_the_frame_it_was_chosen_on(demo_store, demo_set):
    from vlascope_gym.agents.openvla_preprocessing import openvla_libero_image
    from vlascope_gym.data.dataset import RolloutDataset

    ds = RolloutDataset(demo_store)
    T = int(ds.lengths[0])
    assert len(demo_set) == int(ds.lengths.sum()) and demo_set.noops_dropped == 0
    assert np.array_equal(demo_set.images[0], openvla_libero_image(ds.frames(0)[0], False))
    last = openvla_libero_image(ds.frames(0)[T - 1], False)
    assert np.array_equal(demo_set.images[T - 1], last)
    assert np.array_equal(demo_set.commands[:T], ds[0].commands)
    assert demo_set.prompts[0][-1] == 29871
    train, held = demo_set.split([1])
    assert set(demo_set.init_states[held]) == {1} and set(demo_set.init_states[train]) == {0}


def test_demo_set_can_leave_out_the_oracles_waits_as_openvla_leaves_out_no_ops(demo_store):
    from vlascope_gym.agents.openvla_preprocessing import openvla_libero_image
    from vlascope_gym.agents.tinyvla.tokenizer import build_tokenizer
    from vlascope_gym.data.dataset import RolloutDataset
    from vlascope_gym.training import load_demo_set
    from vlascope_gym.training.demo_set import noop_steps

    ds = RolloutDataset(demo_store)
    # The oracle holds still while its fingers close and open: those steps are no-ops, the
    # step that changes the gripper is not.
    waits = [noop_steps(ds[i].commands) for i in range(len(ds))]
    assert all(w.sum() >= 4 for w in waits)
    moving = load_demo_set(demo_store, build_tokenizer(), progress=False, drop_noops=True)
    assert moving.noops_dropped == sum(int(w.sum()) for w in waits)
    assert len(moving) == int(ds.lengths.sum()) - moving.noops_dropped
    used = np.flatnonzero(~waits[0])
    assert np.array_equal(moving.commands[: len(used)], ds[0].commands[used])
    last = openvla_libero_image(ds.frames(0)[used[-1]], False)
    assert np.array_equal(moving.images[len(used) - 1], last)
    assert not noop_steps(moving.trajectories[0]).any()
    changes = np.flatnonzero(np.diff(ds[0].commands[:, 6]) != 0) + 1
    # The episode ends on success, once the bowl stands on the plate: one change, the close.
    assert len(changes) >= 1 and not waits[0][changes].any()
    with pytest.raises(ValueError, match="drop_noops must be True or False"):
        load_demo_set(demo_store, build_tokenizer(), progress=False, drop_noops="yes")
    with pytest.raises(ValueError, match=r"commands must have shape \(T, 7\)"):
        noop_steps(np.zeros((3, 6)))


def test_demo_set_is_the_same_read_on_several_threads(demo_store, demo_set):
    from vlascope_gym.agents.tinyvla.tokenizer import build_tokenizer
    from vlascope_gym.training import load_demo_set

    again = load_demo_set(demo_store, build_tokenizer(), progress=False, threads=3)
    np.testing.assert_array_equal(again.images, demo_set.images)
    np.testing.assert_array_equal(again.commands, demo_set.commands)
    with pytest.raises(ValueError, match="threads must be an int in 1-256"):
        load_demo_set(demo_store, build_tokenizer(), progress=False, threads=0)


@pytest.mark.parametrize("featurizer", ["patch", "conv"])
def test_train_bc_learns_and_the_checkpoint_runs_through_openvla_agent(
    demo_set, tmp_path, featurizer
):
    from vlascope_gym.agents import OpenVLAAgent
    from vlascope_gym.training import BCConfig, train_bc

    config = BCConfig(epochs=40, featurizer=featurizer, **SMALL)
    result = train_bc(demo_set, tmp_path / "ckpt", config, progress=False, max_steps=60)
    history = result.record["history"]
    assert history[-1]["train_loss"] < 0.8 * history[0]["train_loss"]
    assert 0.0 <= history[-1]["val_token_accuracy"] <= 1.0
    files = sorted(p.name for p in (tmp_path / "ckpt").iterdir())
    assert "model.safetensors" in files and "training.json" in files
    assert not any(f.endswith((".bin", ".pt", ".pkl")) for f in files)
    record = json.loads((tmp_path / "ckpt" / "training.json").read_text())
    assert record["demonstrations"]["used"] == 2 and record["optimizer_steps"] == 60
    assert record["config"]["seed"] == 0 and record["wall_time_s"] > 0

    config_json = json.loads((tmp_path / "ckpt" / "config.json").read_text())
    assert config_json["featurizer"] == featurizer
    stats = config_json["norm_stats"]["libero_spatial_no_noops"]
    train_trajs = [demo_set.trajectories[0]]  # init state 0; state 1 is validation
    assert np.allclose(stats["action"]["q99"], dataset_statistics(train_trajs)["action"]["q99"])

    agent = OpenVLAAgent.from_pretrained(tmp_path / "ckpt", unnorm_key="libero_spatial")
    assert (agent.d_h, agent.z0_dim) == (32, 64)
    agent.reset()
    obs = {
        "agentview_image": np.zeros((64, 64, 3), np.uint8),
        "instruction": "pick up the black bowl between the plate and the ramekin and place it "
        "on the plate",
    }
    step = agent.act(obs)
    assert step.action.shape == (7,) and np.all(np.isfinite(step.representation))


def test_train_bc_resumes_exactly(demo_set, tmp_path):
    from vlascope_gym.training import BCConfig, train_bc

    config = BCConfig(epochs=4, save_every=3, **SMALL)
    whole = train_bc(demo_set, tmp_path / "whole", config, progress=False, max_steps=8)
    train_bc(demo_set, tmp_path / "split", config, progress=False, max_steps=5)
    resumed = train_bc(demo_set, tmp_path / "split", config, progress=False, max_steps=8)
    assert resumed.record["optimizer_steps"] == 8
    from safetensors.torch import load_file

    a = load_file(tmp_path / "whole" / "model.safetensors")
    b = load_file(tmp_path / "split" / "model.safetensors")
    assert a.keys() == b.keys()
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert whole.record["history"][-1]["train_loss"] == pytest.approx(
        resumed.record["history"][-1]["train_loss"]
    )
    # Another configuration does not silently continue the state.
    other = BCConfig(epochs=4, save_every=3, **{**SMALL, "lr": 1e-3})
    with pytest.raises(ValueError, match="another configuration"):
        train_bc(demo_set, tmp_path / "split", other, progress=False, max_steps=9)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"hidden_size": 30, "num_heads": 4}, "must divide hidden_size"),
        ({"patch_size": 30}, "patch_size must divide 224"),
        ({"lr": float("nan")}, "lr must be in"),
        ({"lr": 5.0}, "lr must be in"),
        ({"epochs": 0}, "epochs must be an int"),
        ({"dtype": "float16"}, "dtype must be"),
        ({"featurizer": "vit"}, "featurizer must be 'patch' or 'conv'"),
        ({"featurizer": "conv", "patch_size": 14}, "multiple of 4, got 14"),
    ],
)
def test_bc_config_rejects_bad_values(change, message):
    from vlascope_gym.training import BCConfig

    with pytest.raises(ValueError, match=message):
        BCConfig(**change).validate()


def test_bc_command_trains_and_records_the_no_op_choice(demo_store, tmp_path, capsys):
    from vlascope_gym.data.dataset import RolloutDataset
    from vlascope_gym.training.demo_set import noop_steps

    small = ["--hidden-size", "32", "--layers", "1", "--heads", "2", "--vision-dim", "16"]
    small += ["--patch-size", "56", "--batch-size", "8", "--val-init-states", "1"]
    waits = sum(int(noop_steps(r.commands).sum()) for r in RolloutDataset(demo_store))
    for flags, dropped in (([], 0), (["--drop-noops"], waits)):
        out = tmp_path / f"ck{len(flags)}"
        code = main(["bc", str(demo_store), "--out", str(out), "--max-steps", "2", *small, *flags])
        assert code == 0
        assert f"{dropped} no-op steps left out" in capsys.readouterr().out
        record = json.loads((out / "training.json").read_text())
        assert record["demonstrations"]["noop_steps_dropped"] == dropped
        assert json.loads((out / "config.json").read_text())["featurizer"] == "conv"


def test_bc_command_refuses_a_store_without_frames(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["bc", str(tmp_path), "--out", str(tmp_path / "c")])
    assert exit_info.value.code == 2
    assert "not a rollout store" in capsys.readouterr().err


def test_action_token_loss_is_the_full_vocabulary_cross_entropy_with_zero_text_rows():
    from vlascope_gym.training.bc import action_token_loss

    torch.manual_seed(0)
    action_logits = torch.randn(4, 7, 256) * 3
    targets = torch.randint(0, 256, (4, 7))
    full = torch.cat([action_logits, torch.zeros(4, 7, 1000)], dim=-1)
    expected = torch.nn.functional.cross_entropy(full.flatten(0, 1), targets.flatten())
    assert float(action_token_loss(action_logits, targets, 1000)) == pytest.approx(
        float(expected), rel=1e-6
    )
