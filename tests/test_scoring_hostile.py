"""Hostile and absurd input to the scorer, the monitor and a bundle on disk (issue 14, 1-6).

Every rejection must name what is wrong and leave the session, the env and the bundle as
they were, so that the next valid input continues as if the bad one had not been sent.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import tracemalloc
import zipfile

import gymnasium as gym
import numpy as np
import onnx
import pytest
from env_helpers import CountSteps

from vlascope_gym import scoring
from vlascope_gym.agents import AgentStep
from vlascope_gym.scoring import runtime
from vlascope_gym.scoring.bounds import BOUND_FACTOR
from vlascope_gym.scoring.runtime import BundleError, load
from vlascope_gym.taxonomy import SHIFT_TYPES
from vlascope_gym.wrappers import RiskMonitorWrapper


@pytest.fixture(scope="module")
def builtin():
    return load("builtin")


def valid_steps(scorer, n, seed=0):
    """Commands in the action space and representations near the training scale."""
    rng = np.random.default_rng(seed)
    return [(rng.uniform(-1, 1, 7), rng.normal(0.5, 0.3, scorer.d_h)) for _ in range(n)]


def state(session):
    return (session.step, session.risk, session.logit, session.action_features.tolist())


def same(a, b):
    return a == b or (np.isnan(a) and np.isnan(b))


# -- item 1: one absurd value must not switch monitoring off -----------------------------

ABSURD = {
    "command 1e308": (np.full(7, 1e308), None, r"command element 0 is 1e\+308, far outside"),
    "tx 1e20": (np.r_[1e20, np.zeros(6)], None, r"command element 0 is 1e\+20, far outside"),
    "representation 1e200": (None, 1e200, r"representation element 0 is 1e\+200, far outside"),
    "gripper 101": (np.r_[np.zeros(6), 101.0], None, r"command element 6 is 101.*<= 100"),
}


@pytest.mark.parametrize("name", ABSURD)
def test_one_absurd_value_is_rejected_and_the_episode_goes_on(builtin, name):
    command, rep, match = ABSURD[name]
    probs = dict.fromkeys(SHIFT_TYPES, 0.0) | {"camera": 1.0}
    session = builtin.session("camera", type_probs=probs, ood_score=0.9)
    reference = builtin.session("camera", type_probs=probs, ood_score=0.9)
    for k, (c, h) in enumerate(valid_steps(builtin, 60)):
        if k in (3, 20):  # before and after k_min
            before = state(session)
            bad_c = c if command is None else command
            bad_h = h if rep is None else np.full(builtin.d_h, rep)
            with pytest.raises(ValueError, match=match):
                session.update(bad_c, bad_h)
            assert state(session) == before
        assert same(session.update(c, h), reference.update(c, h))
    assert 0.0 < session.risk < 1.0
    assert state(session) == state(reference)


def test_the_bound_is_a_multiple_of_the_recorded_training_range(builtin):
    ranges = builtin.training_ranges
    assert ranges.command_limits.tolist() == [BOUND_FACTOR] * 7  # trained on [-1, 1]
    session = builtin.session("light", type_probs=dict.fromkeys(SHIFT_TYPES, 1 / 7), ood_score=0.9)
    session.update(np.full(7, 0.99 * BOUND_FACTOR))  # far, but within the documented bound
    with pytest.raises(ValueError, match=r"expected \|value\| <= 100 \(100 x the largest"):
        session.update(np.full(7, 1.01 * BOUND_FACTOR))
    limit = ranges.representation_limit
    session.check(np.zeros(7), np.full(builtin.d_h, 0.99 * limit))
    with pytest.raises(ValueError, match="representation element 5 is"):
        session.check(np.zeros(7), np.r_[np.zeros(5), -1.01 * limit, np.zeros(builtin.d_h - 6)])


def test_characterize_rejects_an_absurd_z0(builtin):
    with pytest.raises(ValueError, match=r"z0 element 0 is 1e\+308, far outside the training"):
        builtin.characterize(np.full(builtin.z0_dim, 1e308))
    with pytest.raises(ValueError, match="z0 element 3 is -1e"):
        builtin.predict_ood(np.r_[np.zeros(3), -1e10, np.zeros(builtin.z0_dim - 4)][None])
    ok = builtin.characterize(np.zeros(builtin.z0_dim))
    assert 0.0 <= ok.score <= 1.0


def test_a_fitted_model_records_and_applies_its_training_ranges(tmp_path):
    rollouts = scoring.make_synthetic_rollouts(
        n_tasks=3, n_id=4, n_ood=4, d_model=4, d_h=16, budget=40, seed=0
    ).materialize()
    model = scoring.VLAScope(n_components=4).fit(rollouts)
    ranges = model.training_ranges_
    commands = np.concatenate([r.commands for r in rollouts])
    assert ranges.command_min == tuple(commands.min(axis=0).tolist())
    assert ranges.z0_max == max(float(r.z0.max()) for r in rollouts)
    ood = [r for r in rollouts if r.is_ood and r.T > model.k_min]
    assert ranges.representation_max == max(
        float(r.representations[model.k_min - 1 : r.T - 1].max()) for r in ood
    )
    with pytest.raises(ValueError, match="z0 element 0 is 1e"):
        model.characterize(np.full(model.z0_dim, 1e308))
    with pytest.raises(ValueError, match="command element 0 is 1e"):
        model.session("light").update(np.full(7, 1e308), np.zeros(16))
    manifest = load(model.export(tmp_path / "b")).manifest
    assert manifest["training_ranges"] == ranges.to_dict()


def test_a_session_without_ranges_still_cannot_overflow(builtin):
    probs = dict.fromkeys(SHIFT_TYPES, 1 / 7)
    session = scoring.RiskSession(builtin.risk_params, "camera", None, probs, 0.9)  # no ranges
    with pytest.raises(ValueError, match="the running sums could overflow"):
        session.update(np.full(7, 1e308), np.zeros(builtin.d_h))
    assert session.step == 0


# -- items 1 and 2: the monitor -----------------------------------------------------------


def monitored(**kwargs):
    inner = CountSteps(gym.make("Pendulum-v1", max_episode_steps=200))
    return RiskMonitorWrapper(inner, scorer="builtin", gate=False, **kwargs), inner


def agent_step(c, h, z0=None):
    return AgentStep(action=np.zeros(1, np.float32), command=c, representation=h, initial=z0)


@pytest.mark.parametrize(
    ("at", "command", "rep", "match"),
    [
        (3, np.full(7, 1e308), None, r"step 3: command element 0 is 1e\+308"),
        (13, None, np.full(256, 1e200), r"step 13: representation element 0 is 1e\+200"),
    ],
)
def test_the_monitor_refuses_a_bad_step_before_the_env_moves(builtin, at, command, rep, match):
    env, inner = monitored(alarm=1e-6)
    env.reset(seed=0)
    z0 = np.random.default_rng(1).normal(0.0, 0.05, builtin.z0_dim)
    risks = []
    for k, (c, h) in enumerate(valid_steps(builtin, 60), start=1):
        if k == at:
            bad = agent_step(c if command is None else command, h if rep is None else rep)
            with pytest.raises(ValueError, match=match):
                env.step(bad)
            assert inner.steps == env.risk_step == k - 1
            assert env.session.step == k - 1
        *_, info = env.step(agent_step(c, h, z0 if k == 1 else None))
        assert info["risk_step"] == env.session.step == inner.steps == k
        risks.append(info["failure_risk"])
    assert np.isfinite(risks).sum() == 60 - builtin.k_min + 1
    assert info["alarm"]


# -- item 3: the manifest is validated field by field --------------------------------------


@pytest.fixture
def bundle_copy(tmp_path):
    return shutil.copytree(runtime.BUILTIN_PATH, tmp_path / "bundle")


def edit(path, changes):
    """Rewrite ``path``'s manifest with ``{"a/b": value}`` changes (nested keys by ``/``)."""
    manifest = json.loads((path / "manifest.json").read_text())
    for where, value in changes.items():
        *parents, key = where.split("/")
        target = manifest
        for p in parents:
            target = target[p]
        target[key] = value
    (path / "manifest.json").write_text(json.dumps(manifest))


MANIFEST_EDITS = {
    "k_min 1": ({"k_min": 1}, r"k_min is 1, expected an integer in \[2, 10000\]"),
    "k_min 0": ({"k_min": 0}, r"k_min is 0, expected an integer in \[2"),
    "k_min -3": ({"k_min": -3}, r"k_min is -3, expected"),
    "k_min true": ({"k_min": True}, r"k_min is True, expected an integer"),
    "k_min 5 twice": ({"k_min": 5, "risk/k_min": 5}, r"params.k_min is 10, expected 5"),
    "risk.k_min": ({"risk/k_min": 5}, r"risk.k_min is 5, expected the manifest's k_min 10"),
    "threshold NaN": ({"ood_threshold": float("nan")}, r"ood_threshold is nan, expected a nu"),
    "threshold < 0": ({"ood_threshold": -0.5}, r"ood_threshold is -0.5, expected a number"),
    "threshold str": ({"ood_threshold": "0.5"}, r"ood_threshold is '0.5', expected a number"),
    "type gate type": (
        {"type_gates": {"weather": 0.5}},
        r"type_gates names unknown shift types \['weather'\]; use some of",
    ),
    "type gate 1.5": (
        {"type_gates": {"language": 1.5}},
        r"type_gates\['language'\] must be a probability in \[0, 1\], got 1.5",
    ),
    "type gate NaN": ({"type_gates": {"language": float("nan")}}, r"type_gates.*got nan"),
    "type gates list": ({"type_gates": [0.5]}, r"type_gates must be None or a mapping"),
    "type gates restated": (
        {"type_gates": {"language": 0.5}, "params/type_gates": None, "params/type_gate_fpr": None},
        r"params.type_gates is None, expected \{'language': 0.5\}",
    ),
    "calibrated gates lose the stated one": (
        {"type_gates/language": 0.4},
        r"params.type_gates is \{'language': 0.5\}, expected \{'background'",
    ),
    "type gate fpr": ({"params/type_gate_fpr": 2}, r"params.type_gates is \{'language': 0.5\}"),
    "aggregation": (
        {"risk/aggregation": {"kind": "ema", "ema_alpha": 0.1, "window": 10}},
        r"params.aggregation is 'cumulative', expected 'ema'",
    ),
    "aggregation kind": ({"risk/aggregation/kind": "median"}, r"risk.aggregation: aggregation"),
    "alarm steps": ({"alarm/steps": [500, 600]}, r"'alarm' is invalid: steps is \[500, 600\]"),
    "alarm threshold": ({"alarm/threshold": 2.0}, r"'alarm' is invalid: threshold is 2.0"),
    "null alarm": ({"alarm": None}, r"'alarm' is invalid: it is a NoneType, not an object"),
    "null risk": ({"risk": None}, r"risk is None, expected an object"),
    "null dimensions": ({"dimensions": None}, r"dimensions is None, expected an object"),
    "null files": ({"files": None}, r"files is None, expected an object"),
    "null file entry": ({"files/risk.onnx": None}, r"files.risk.onnx is None, expected an obj"),
    "null d_h": ({"dimensions/d_h": None}, r"dimensions.d_h is None, expected an integer"),
    "null aggregation": ({"risk/aggregation": None}, r"risk.aggregation is None, expected"),
    "null params": ({"params": None}, r"params is None, expected an object"),
    "null ranges": ({"training_ranges": None}, r"training_ranges: must be an object"),
    "huge range": (
        {"training_ranges/representation/max": 1e300},
        r"training_ranges: representation.max is \[1e\+300\], expected magnitudes <= 1e\+100",
    ),
    "z0 odd": ({"dimensions/z0": 511}, r"dimensions.z0 is 511, expected 2 x d_model = 512"),
    "columns": ({"risk/action_columns": [0, 0]}, r"risk.action_columns is \[0, 0\], expected"),
}


@pytest.mark.parametrize("name", MANIFEST_EDITS)
def test_every_manifest_field_is_validated(bundle_copy, name):
    changes, match = MANIFEST_EDITS[name]
    edit(bundle_copy, changes)
    before = {p.name: p.read_bytes() for p in bundle_copy.iterdir()}
    with pytest.raises(BundleError, match="manifest.json: " + match):
        load(bundle_copy)
    assert {p.name: p.read_bytes() for p in bundle_copy.iterdir()} == before


def test_a_manifest_without_training_ranges_is_refused(bundle_copy):
    manifest = json.loads((bundle_copy / "manifest.json").read_text())
    del manifest["training_ranges"]
    (bundle_copy / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(BundleError, match="missing field 'training_ranges'.*re-export"):
        load(bundle_copy)


def test_a_deeply_nested_manifest_is_a_bundle_error(bundle_copy):
    (bundle_copy / "manifest.json").write_text("[" * 100_000 + "]" * 100_000)
    with pytest.raises(BundleError, match="nested too deeply"):
        load(bundle_copy)


# -- items 4 and 5: the graph and array files -----------------------------------------------


def rehash(path, name):
    edit(
        path, {f"files/{name}": {"sha256": hashlib.sha256((path / name).read_bytes()).hexdigest()}}
    )


def test_a_graph_with_external_data_is_refused(bundle_copy):
    graph = onnx.load_model(bundle_copy / "ood_binary.onnx")
    onnx.save_model(
        graph,
        bundle_copy / "ood_binary.onnx",
        save_as_external_data=True,
        all_tensors_to_one_file=True,
        location="weights.bin",
        size_threshold=0,
    )
    assert (bundle_copy / "weights.bin").is_file()
    rehash(bundle_copy, "ood_binary.onnx")
    with pytest.raises(BundleError, match="ood_binary.onnx: tensor .* external file"):
        load(bundle_copy)


def test_an_oversized_stream_member_is_refused_before_it_is_decompressed(bundle_copy):
    npz = bundle_copy / "risk_stream.npz"
    with np.load(npz) as arrays:
        kept = {k: arrays[k] for k in arrays.files if k != "x_mean"}
    n = 50_000_000  # 400 MB of float64 zeros, a few hundred kB compressed
    with zipfile.ZipFile(npz, "w", zipfile.ZIP_DEFLATED) as z:
        with z.open("x_mean.npy", "w", force_zip64=True) as f:
            np.lib.format.write_array_header_1_0(
                f, {"descr": "<f8", "fortran_order": False, "shape": (n,)}
            )
            block = bytes(1 << 22)
            for _ in range(n * 8 // len(block)):
                f.write(block)
        for k, a in kept.items():
            with z.open(f"{k}.npy", "w") as f:
                np.lib.format.write_array(f, a)
    assert npz.stat().st_size < 5_000_000
    rehash(bundle_copy, "risk_stream.npz")
    tracemalloc.start()
    try:
        with pytest.raises(BundleError, match=r"x_mean is float64 \(50000000,\), expected "):
            load(bundle_copy)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 100e6


def test_a_corrupt_stream_file_is_a_bundle_error(bundle_copy):
    (bundle_copy / "risk_stream.npz").write_bytes(b"PK\x03\x04 not a zip archive")
    rehash(bundle_copy, "risk_stream.npz")
    with pytest.raises(BundleError, match="risk_stream.npz: unreadable"):
        load(bundle_copy)


# -- item 6: "builtin" is the package's bundle ----------------------------------------------


def test_builtin_means_the_package_bundle_with_a_warning_when_a_folder_shadows_it(
    bundle_copy, tmp_path, monkeypatch
):
    monkeypatch.chdir(tmp_path)
    shutil.copytree(bundle_copy, tmp_path / "builtin")
    with pytest.warns(UserWarning, match=r"loads the bundle shipped in the package.*'./builtin'"):
        assert load("builtin").path == runtime.BUILTIN_PATH
    assert load("./builtin").path.resolve() == (tmp_path / "builtin").resolve()
