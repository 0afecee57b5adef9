"""OpenVLAAgent on TinyVLA: preprocessing, prompt, decoding, captures, loading and errors."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from PIL import Image

from vlascope_gym.agents.action_tokens import (
    ActionTokenizer,
    action_stats,
    env_action,
    unnormalize,
)
from vlascope_gym.agents.openvla_preprocessing import (
    center_crop,
    jpeg_roundtrip,
    lanczos_resize,
    openvla_libero_image,
    rotate_180,
)

torch = pytest.importorskip("torch")
pytest.importorskip("transformers")

from vlascope_gym.agents import OpenVLAAgent, TinyVLA  # noqa: E402
from vlascope_gym.agents.openvla import openvla_prompt  # noqa: E402
from vlascope_gym.agents.tinyvla import DEFAULT_NORM_STATS, DEFAULT_UNNORM_KEY  # noqa: E402

# transformers 4.40 loads remote code with importlib's deprecated load_module().
pytestmark = pytest.mark.filterwarnings("ignore:the load_module\\(\\) method is deprecated")

INSTRUCTION = "Pick up the black bowl between the plate and the ramekin and place it on the plate"


def bin_center(i: int) -> float:
    """Hand formula: centre of bin i of linspace(-1, 1, 256)."""
    return -1.0 + (2 * i + 1) / 255


@pytest.fixture(scope="module")
def tiny_dir(tmp_path_factory):
    return TinyVLA(seed=0, hidden_size=32).save_pretrained(tmp_path_factory.mktemp("tinyvla"))


@pytest.fixture(scope="module")
def agent(tiny_dir):
    torch.set_num_threads(1)  # the CI machine's 2 cores are shared
    return OpenVLAAgent.from_pretrained(tiny_dir, unnorm_key="libero_spatial")


def render(seed: int = 0, size: int = 256) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (size, size, 3), dtype=np.uint8)


def obs_of(image: np.ndarray, instruction: str = INSTRUCTION) -> dict:
    return {"agentview_image": image, "instruction": instruction}


# --- decoding and unnormalisation, against hand-computed values ---------------------------


def test_decode_matches_hand_computed_bin_centres():
    ids = np.array([31999, 31998, 31872, 31745, 31744, 100, 32010])
    # 32000 - id - 1 = 0, 1, 127, 254, 255 -> clipped 254, 31899 -> 254, -11 -> 0
    expected = [bin_center(0), bin_center(1), 0.0, bin_center(254), bin_center(254)]
    expected += [bin_center(254), bin_center(0)]
    np.testing.assert_allclose(ActionTokenizer().decode(ids), expected, atol=1e-12)


def test_encode_is_openvla_digitize():
    scheme = ActionTokenizer()
    x = np.array([-1.0, -0.999, 0.0, 0.5, 1.0, 3.0])
    # np.digitize against linspace(-1, 1, 256): -1 -> 1, 0 -> 128, 0.5 -> 192, 1 -> 256
    assert scheme.encode(x).tolist() == [31999, 31999, 31872, 31808, 31744, 31744]
    centres = scheme.decode(scheme.encode(np.linspace(-0.99, 0.99, 50)))
    assert np.all(np.abs(centres - np.linspace(-0.99, 0.99, 50)) <= 1 / 255 + 1e-12)


def test_unnormalize_matches_hand_computed():
    stats = action_stats(
        {
            "d": {
                "action": {
                    "q01": [-0.5] * 6 + [0.0],
                    "q99": [1.5] * 6 + [1.0],
                    "mask": [True] * 6 + [False],
                }
            }
        },
        "d",
    )
    u = np.array([bin_center(0), 0.0, bin_center(254), -1.0, 1.0, 0.5, bin_center(200)])
    expected = [1 / 255 - 0.5, 0.5, 1.5 - 1 / 255, -0.5, 1.5, 1.0, bin_center(200)]
    np.testing.assert_allclose(unnormalize(u, stats), expected, atol=1e-12)


def test_missing_mask_unnormalizes_every_dimension():
    stats = action_stats({"d": {"action": {"q01": [0.0] * 7, "q99": [2.0] * 7}}}, "d")
    np.testing.assert_allclose(unnormalize(np.zeros(7), stats), np.ones(7))


def test_env_action_maps_gripper_and_keeps_the_rest():
    command = np.array([1.7, -0.2, 0.0, 0.1, -1.3, 0.05, bin_center(254)])
    action = env_action(command)
    assert action.dtype == np.float32
    np.testing.assert_allclose(action[:6], command[:6], rtol=1e-6)  # no clipping
    assert action[6] == -1.0  # g ~ 1: open
    assert env_action(np.r_[np.zeros(6), bin_center(127)])[6] == 1.0  # g = 0: close
    assert env_action(np.r_[np.zeros(6), 0.51])[6] == -1.0
    with pytest.raises(ValueError, match=r"shape \(7,\)"):
        env_action(np.zeros(6))


def test_action_stats_errors_name_the_problem():
    with pytest.raises(KeyError, match="available keys"):
        action_stats({"a": {}}, "b")
    with pytest.raises(ValueError, match="'q01' and 'q99'"):
        action_stats({"a": {"action": {"q01": [0.0]}}}, "a")


# --- image preprocessing -------------------------------------------------------------------


def test_rotate_180_and_orientation_of_the_full_chain():
    img = np.zeros((256, 256, 3), np.uint8)
    img[:, :128] = (255, 0, 0)  # left half red, right half blue in the render
    img[:, 128:] = (0, 0, 255)
    np.testing.assert_array_equal(rotate_180(img), img[::-1, ::-1])
    out = openvla_libero_image(img, center_crop_image=False)
    assert out.shape == (224, 224, 3) and out.dtype == np.uint8
    assert out[112, 10, 2] > 200 and out[112, 10, 0] < 50  # left is blue after the rotation
    assert out[112, 213, 0] > 200 and out[112, 213, 2] < 50


def test_lanczos_resize_keeps_constants_and_matches_pillow_on_smooth_images():
    flat = np.full((256, 256, 3), 77, np.uint8)
    np.testing.assert_array_equal(lanczos_resize(flat), np.full((224, 224, 3), 77, np.uint8))
    yy, xx = np.mgrid[0:256, 0:256]
    smooth = np.stack([xx, yy, (xx + yy) // 2], -1).astype(np.uint8)
    pillow = np.asarray(Image.fromarray(smooth).resize((224, 224), Image.Resampling.LANCZOS))
    assert np.abs(lanczos_resize(smooth).astype(int) - pillow).max() <= 1


def test_center_crop_samples_the_central_box_bilinearly():
    ramp = np.tile(np.arange(224, dtype=np.uint8)[None, :, None], (224, 1, 3))
    out = center_crop(ramp)
    side = np.sqrt(0.9)
    x = (1 - side) / 2 * 223 + np.arange(224) * side  # corner-aligned sample positions
    expected = np.floor(x / 255 * 255.5)  # bilinear on a ramp is exact; TF's uint8 conversion
    assert np.abs(out[100, :, 0].astype(float) - expected).max() <= 1
    assert np.all(out[:, :, 0] == out[0:1, :, 0])  # rows identical: vertical crop of a constant


def test_jpeg_roundtrip_is_lossy_but_close():
    yy, xx = np.mgrid[0:256, 0:256]
    smooth = np.stack([xx, yy, (xx + yy) // 2], -1).astype(np.uint8)
    out = jpeg_roundtrip(smooth)
    diff = np.abs(out.astype(int) - smooth)
    assert out.shape == smooth.shape and 0 < diff.mean() < 4


def test_preprocessing_rejects_bad_images():
    with pytest.raises(ValueError, match=r"\(H, W, 3\) uint8"):
        openvla_libero_image(np.zeros((64, 64, 3), np.float32))
    with pytest.raises(ValueError, match=r"\(H, W, 3\) uint8"):
        openvla_libero_image(np.zeros((64, 64), np.uint8))


# --- prompt and model inputs ---------------------------------------------------------------


def test_prompt_and_token_29871_appended_with_mask(agent):
    assert (
        openvla_prompt("Put It Down")
        == "In: What action should the robot take to put it down?\nOut:"
    )
    inputs = agent.prepare_inputs(obs_of(render()))
    plain = agent.processor.tokenizer(openvla_prompt(INSTRUCTION))["input_ids"]
    ids = inputs["input_ids"][0].tolist()
    assert ids[0] == 1 and ids[:-1] == plain and ids[-1] == 29871
    assert inputs["attention_mask"].shape == inputs["input_ids"].shape
    assert bool(inputs["attention_mask"].all())
    assert tuple(inputs["pixel_values"].shape) == (1, 6, 224, 224)


def test_29871_is_not_appended_twice(tiny_dir):
    base = OpenVLAAgent.from_pretrained(tiny_dir)

    def processor_ending_with_29871(prompt, image):
        out = base.processor(prompt, image)
        out["input_ids"] = torch.cat([out["input_ids"], torch.tensor([[29871]])], 1)
        out["attention_mask"] = torch.ones_like(out["input_ids"])
        return out

    agent = OpenVLAAgent(base.model, processor_ending_with_29871, base.norm_stats)
    ids = agent.prepare_inputs(obs_of(render()))["input_ids"][0].tolist()
    assert ids[-1] == 29871 and ids[-2] != 29871


# --- captures against a manual forward -----------------------------------------------------


def manual_forward(agent, obs):
    """OpenVLA's multimodal forward written out by hand, without hooks or generate()."""
    model = agent.model
    inputs = agent.prepare_inputs(obs)
    ids, pixel_values = inputs["input_ids"], inputs["pixel_values"]
    with torch.no_grad():
        patches = model.projector(model.vision_backbone(pixel_values))
        text = model.get_input_embeddings()(ids)
        embeds = torch.cat([text[:, :1], patches, text[:, 1:]], dim=1)
        out = model.language_model(inputs_embeds=embeds, output_hidden_states=True)
    n_patches = patches.shape[1]
    initial = torch.cat([embeds[0, 1 : 1 + n_patches].mean(0), embeds[0, 1 + n_patches :].mean(0)])
    return n_patches, initial.numpy(), out.hidden_states[-1][0, -1].numpy(), out.logits[0, -1]


def test_captures_equal_a_manual_forward_at_the_documented_positions(agent):
    obs = obs_of(render(3))
    agent.reset()
    step = agent.act(obs)
    n_patches, initial, representation, logits = manual_forward(agent, obs)
    assert n_patches == 256
    assert step.initial.shape == (2 * agent.d_model,) and step.initial.dtype == np.float32
    assert step.representation.shape == (agent.d_model,)
    np.testing.assert_allclose(step.initial, initial, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(step.representation, representation, rtol=1e-5, atol=1e-6)
    # The captured state is the one that emits the first action token.
    first_token = int(torch.argmax(logits))
    head = agent.model.get_output_embeddings()
    assert int(torch.argmax(head(torch.as_tensor(step.representation)))) == first_token
    tokens = agent.generate(agent.prepare_inputs(obs), capture_initial=False).token_ids
    assert tokens[0] == first_token
    # Not some other position: the state one token earlier differs.
    assert not np.allclose(step.representation, manual_forward_prev(agent, obs), atol=1e-3)


def manual_forward_prev(agent, obs):
    model = agent.model
    inputs = agent.prepare_inputs(obs)
    with torch.no_grad():
        out = model(**inputs, output_hidden_states=True)
    return out.hidden_states[-1][0, -2].numpy()


def test_command_is_the_hand_decoded_generation(agent):
    obs = obs_of(render(5))
    tokens = agent.generate(agent.prepare_inputs(obs), capture_initial=False).token_ids
    assert len(tokens) == 7 and np.all((tokens >= 31744) & (tokens < 32000))
    stats = DEFAULT_NORM_STATS[DEFAULT_UNNORM_KEY]["action"]
    expected = []
    for j, token in enumerate(tokens):
        u = bin_center(min(max(32000 - int(token) - 1, 0), 254))
        lo, hi = stats["q01"][j], stats["q99"][j]
        expected.append(lo + (u + 1) / 2 * (hi - lo) if stats["mask"][j] else u)
    step = agent.act(obs)
    np.testing.assert_allclose(step.command, expected, atol=1e-12)
    g = expected[6]
    assert step.action[6] == -np.sign(2 * g - 1)
    assert agent.last_step is step


def test_command_equals_the_models_own_predict_action(agent):
    obs = obs_of(render(6))
    inputs = agent.prepare_inputs(obs)
    reference = agent.model.predict_action(**inputs, unnorm_key=agent.unnorm_key, do_sample=False)
    np.testing.assert_allclose(agent.act(obs).command, reference, atol=1e-12)


def test_initial_only_on_the_first_act_after_reset(agent):
    agent.reset()
    first = agent.act(obs_of(render(1)))
    second = agent.act(obs_of(render(2)))
    assert first.initial is not None and second.initial is None
    assert not np.allclose(first.representation, second.representation)
    agent.reset()
    assert agent.last_step is None
    assert agent.act(obs_of(render(1))).initial is not None
    llm = agent.model.language_model
    assert not llm._forward_pre_hooks and not llm.get_decoder().norm._forward_hooks


def test_declared_dimensions_are_the_steps_lengths(agent):
    from vlascope_gym.agents import VLAAgent
    from vlascope_gym.agents.base import agent_dims

    agent.reset()
    step = agent.act(obs_of(render(1)))
    assert isinstance(agent, VLAAgent)
    assert agent_dims(agent, "test") == (len(step.initial), len(step.representation))


def test_image_and_language_both_reach_the_captures(agent):
    agent.reset()
    a = agent.act(obs_of(render(1)))
    agent.reset()
    b = agent.act(obs_of(render(2)))
    agent.reset()
    c = agent.act(obs_of(render(1), "put the bowl in the sink"))
    d = agent.d_model
    assert not np.allclose(a.initial[:d], b.initial[:d])  # image half follows the image
    np.testing.assert_allclose(a.initial[d:], b.initial[d:], rtol=1e-6)  # same text
    np.testing.assert_allclose(a.initial[:d], c.initial[:d], rtol=1e-6)  # same image
    assert not np.allclose(a.initial[d:], c.initial[d:])


# --- loading: TinyVLA, the remote-code path, dtype, determinism ----------------------------


def test_tinyvla_is_deterministic_and_leaves_the_global_rng_alone():
    state = torch.random.get_rng_state()
    a, b = TinyVLA(seed=3, hidden_size=16), TinyVLA(seed=3, hidden_size=16)
    assert torch.equal(torch.random.get_rng_state(), state)
    for key, value in a.model.state_dict().items():
        assert torch.equal(value, b.model.state_dict()[key]), key
    c = TinyVLA(seed=4, hidden_size=16)
    head = "language_model.lm_head.weight"
    assert not torch.equal(a.model.state_dict()[head], c.model.state_dict()[head])


def test_remote_code_checkpoint_runs_through_the_same_path(tmp_path, agent):
    """A TinyVLA written as OpenVLA's hub checkpoints are (model_type 'openvla', auto_map)."""
    path = TinyVLA(seed=0, hidden_size=32).save_pretrained(tmp_path / "remote", remote_code=True)
    with pytest.raises(ValueError, match="trust_remote_code=True"):
        OpenVLAAgent.from_pretrained(path)
    remote = OpenVLAAgent.from_pretrained(path, trust_remote_code=True)
    assert type(remote.model).__module__.startswith("transformers_modules")
    obs = obs_of(render(4))
    agent.reset()
    remote.reset()
    mine, theirs = agent.act(obs), remote.act(obs)
    np.testing.assert_array_equal(mine.command, theirs.command)
    np.testing.assert_allclose(mine.representation, theirs.representation, rtol=1e-6)
    np.testing.assert_allclose(mine.initial, theirs.initial, rtol=1e-6)


def test_remote_code_missing_dependency_names_the_install(tmp_path):
    """OpenVLA's remote code imports timm; when it is missing the error says what to install."""
    path = TinyVLA(seed=0, hidden_size=16).save_pretrained(tmp_path / "needs", remote_code=True)
    module = path / "modeling_prismatic.py"
    module.write_text("import vlascope_missing_dependency\n" + module.read_text())
    with pytest.raises(ImportError, match="timm==0.9.16"):
        OpenVLAAgent.from_pretrained(path, trust_remote_code=True)


def test_hidden_size_sets_capture_dimensions_and_bf16_runs(tmp_path):
    path = TinyVLA(seed=1, hidden_size=48, num_heads=4).save_pretrained(tmp_path / "w48")
    agent = OpenVLAAgent.from_pretrained(path, dtype=torch.bfloat16, device="cpu")
    assert agent.dtype == torch.bfloat16
    step = agent.act(obs_of(render(0, size=64)))  # any render size is resized to 224
    assert step.representation.shape == (48,) and step.representation.dtype == np.float32
    assert step.initial.shape == (96,) and np.all(np.isfinite(step.initial))


# --- errors: clear, and nothing lost -------------------------------------------------------


def test_loading_errors_say_what_was_expected(tmp_path, tiny_dir):
    with pytest.raises(FileNotFoundError, match="does not exist"):
        OpenVLAAgent.from_pretrained(tmp_path / "nowhere")
    (tmp_path / "file.bin").write_bytes(b"x")
    with pytest.raises(NotADirectoryError, match="directory"):
        OpenVLAAgent.from_pretrained(tmp_path / "file.bin")
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="no config.json"):
        OpenVLAAgent.from_pretrained(tmp_path / "empty")
    (tmp_path / "llama").mkdir()
    (tmp_path / "llama" / "config.json").write_text(json.dumps({"model_type": "llama"}))
    with pytest.raises(ValueError, match="'llama' checkpoint, not OpenVLA"):
        OpenVLAAgent.from_pretrained(tmp_path / "llama")
    (tmp_path / "no_code").mkdir()
    (tmp_path / "no_code" / "config.json").write_text(json.dumps({"model_type": "openvla"}))
    with pytest.raises(ValueError, match="without the code to load it"):
        OpenVLAAgent.from_pretrained(tmp_path / "no_code", trust_remote_code=True)
    (tmp_path / "broken").mkdir()
    (tmp_path / "broken" / "config.json").write_text("{not json")
    with pytest.raises(ValueError, match="not readable JSON"):
        OpenVLAAgent.from_pretrained(tmp_path / "broken")
    with pytest.raises(KeyError, match="libero_10"):
        OpenVLAAgent.from_pretrained(tiny_dir, unnorm_key="libero_10")


def test_checkpoint_without_action_statistics_is_rejected(tmp_path):
    path = TinyVLA(seed=0, hidden_size=16).save_pretrained(tmp_path / "nostats")
    (path / "dataset_statistics.json").unlink()
    config = json.loads((path / "config.json").read_text())
    config["norm_stats"] = None
    (path / "config.json").write_text(json.dumps(config))
    with pytest.raises(ValueError, match="no action statistics"):
        OpenVLAAgent.from_pretrained(path)


def test_bad_observations_are_rejected_and_the_agent_keeps_working(agent):
    agent.reset()
    good = agent.act(obs_of(render(7)))
    with pytest.raises(KeyError, match="instruction"):
        agent.act({"agentview_image": render(7)})
    with pytest.raises(ValueError, match="non-empty str"):
        agent.act(obs_of(render(7), "  "))
    with pytest.raises(ValueError, match=r"\(H, W, 3\) uint8"):
        agent.act(obs_of(render(7).astype(np.float32)))
    with pytest.raises(TypeError, match="dict"):
        agent.act(render(7))
    assert agent.last_step is good
    agent.reset()
    again = agent.act(obs_of(render(7)))
    np.testing.assert_array_equal(again.command, good.command)
    np.testing.assert_allclose(again.initial, good.initial, rtol=1e-6)


def test_agents_package_imports_without_torch():
    code = (
        "import sys; sys.modules['torch'] = None\n"
        "import vlascope_gym.agents as a\n"
        "assert a.AgentStep is not None\n"
        "try:\n"
        "    a.OpenVLAAgent\n"
        "except ImportError as e:\n"
        "    assert 'pip install \"vlascope-gym[vla]\"' in str(e), e\n"
        "    print('ok')\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.stdout.strip() == "ok", out.stderr


@pytest.mark.parametrize(
    "module_name",
    [
        "vlascope_gym.agents.action_tokens",
        "vlascope_gym.agents.openvla_preprocessing",
        "vlascope_gym.agents.openvla",
        "vlascope_gym.agents.tinyvla.builder",
    ],
)
def test_docstring_examples_run(module_name):
    import doctest
    import importlib

    result = doctest.testmod(importlib.import_module(module_name), optionflags=doctest.ELLIPSIS)
    assert result.attempted > 0 and result.failed == 0


@pytest.mark.parametrize(
    ("field", "value", "match"),
    [
        ("q01", float("nan"), r"\['q01'\]\[2\] is nan, expected a finite number"),
        ("q99", 1e308, r"\['q99'\]\[2\] is 1e\+308, expected a finite number"),
        ("q01", "0.1", r"\['q01'\] must be a non-empty list of numbers"),
        ("mask", "false", r"\['mask'\] must be a list of true/false"),
    ],
)
def test_absurd_action_statistics_are_refused_before_the_weights_load(
    tmp_path, tiny_dir, field, value, match
):
    import shutil

    path = shutil.copytree(tiny_dir, tmp_path / "ckpt")
    stats_file = path / "dataset_statistics.json"
    stats = json.loads(stats_file.read_text())
    action = stats[DEFAULT_UNNORM_KEY]["action"]
    action[field] = list(action.get(field, [True] * 7))
    action[field][2] = value
    stats_file.write_text(json.dumps(stats))
    with pytest.raises(ValueError, match=match):
        OpenVLAAgent.from_pretrained(path, unnorm_key="libero_spatial")


def test_weights_come_from_safetensors(tiny_dir):
    assert list(tiny_dir.glob("*.safetensors")) and not list(tiny_dir.glob("*.bin"))


def test_an_action_rows_head_decodes_as_a_full_head_with_zero_text_rows(tmp_path):
    """``action_head_only``: 256 output rows, every other logit exactly 0; the same actions,
    representations and logits as the full head holding those rows and zeros elsewhere."""
    sizes = dict(hidden_size=32, patch_size=28, fused=False)
    full = TinyVLA(seed=1, **sizes)
    rows = TinyVLA(seed=1, action_head_only=True, spread_action_rows=False, **sizes)
    head = full.model.get_output_embeddings().weight
    assert rows.model.action_rows().shape == (256, 32) and head.shape == (32064, 32)
    with torch.no_grad():
        kept = full.model.action_rows().clone()
        head.zero_()
        full.model.action_rows().copy_(kept)
        for name, value in full.model.state_dict().items():
            if name != "language_model.lm_head.weight":
                rows.model.state_dict()[name].copy_(value)
        rows.model.action_rows().copy_(kept)
    a = OpenVLAAgent.from_pretrained(full.save_pretrained(tmp_path / "full"))
    b = OpenVLAAgent.from_pretrained(rows.save_pretrained(tmp_path / "rows"))
    assert (tmp_path / "rows" / "model.safetensors").stat().st_size < 0.7 * (
        tmp_path / "full" / "model.safetensors"
    ).stat().st_size
    hidden = torch.randn(3, 32)
    with torch.no_grad():
        logits = b.model.get_output_embeddings()(hidden)
        np.testing.assert_allclose(
            logits.numpy(), a.model.get_output_embeddings()(hidden).numpy(), atol=1e-5
        )
    assert (
        logits.shape == (3, 32064) and not logits[:, :31744].any() and logits[:, 31744:32000].all()
    )
    for seed in range(3):
        obs = obs_of(render(seed))
        a.reset()
        b.reset()
        sa, sb = a.act(obs), b.act(obs)
        np.testing.assert_array_equal(sa.command, sb.command)
        np.testing.assert_allclose(sa.representation, sb.representation, rtol=1e-5, atol=1e-6)


def test_an_action_rows_head_cannot_be_tied_to_the_input_embedding():
    with pytest.raises(ValueError, match="pass tie_word_embeddings=False"):
        TinyVLA(seed=0, hidden_size=16, action_head_only=True, tie_word_embeddings=True)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"featurizer": "resnet"}, "featurizer must be one of patch, conv, got 'resnet'"),
        ({"featurizer": "conv", "patch_size": 14}, "multiple of 4, got 14"),
    ],
)
def test_tinyvla_config_names_a_bad_featurizer(kwargs, message):
    with pytest.raises(ValueError, match=message):
        TinyVLA(seed=0, hidden_size=16, **kwargs)
