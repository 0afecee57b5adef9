"""ONNX bundles: contents, parity (session / scikit-learn / ONNX), verification on load."""

import doctest
import hashlib
import json
import shutil
import zipfile

import numpy as np
import onnx
import pytest

from vlascope_gym.scoring import runtime
from vlascope_gym.scoring.export import BUNDLE_FILES
from vlascope_gym.scoring.model import VLAScope
from vlascope_gym.scoring.runtime import BundleError, load
from vlascope_gym.scoring.synthetic import make_synthetic_rollouts
from vlascope_gym.taxonomy import SHIFT_TYPES

SMALL = dict(n_tasks=3, n_id=8, n_ood=4, d_model=16, d_h=32, budget=60, seed=3, shift_strength=2.0)


@pytest.fixture(scope="module")
def rollouts():
    return make_synthetic_rollouts(**SMALL).materialize()


@pytest.fixture(scope="module")
def model(rollouts):
    return VLAScope(n_components=6).fit([r for r in rollouts if r.task_id != 2])


@pytest.fixture(scope="module")
def held_out(rollouts):
    return [r for r in rollouts if r.task_id == 2]


@pytest.fixture(scope="module")
def bundle(model, tmp_path_factory):
    return model.export(tmp_path_factory.mktemp("bundle") / "model")


@pytest.fixture
def copy(bundle, tmp_path):
    return shutil.copytree(bundle, tmp_path / "copy")


def test_bundle_contents(bundle, model):
    assert sorted(p.name for p in bundle.iterdir()) == sorted([*BUNDLE_FILES, "manifest.json"])
    manifest = json.loads((bundle / "manifest.json").read_text())
    assert manifest["format"] == "vlascope-bundle" and manifest["format_version"] == 1
    assert manifest["k_min"] == 10
    assert manifest["dimensions"] == {
        "z0": 32,
        "d_model": 16,
        "d_h": 32,
        "risk_input": 7 + 14 + 32,
        "risk_model_features": 7 + 14 + 6,
    }
    assert manifest["shift_types"] == list(SHIFT_TYPES)
    assert manifest["risk_input_layout"]["actions"][0] == "gripper_mean"
    assert manifest["risk"]["model_features"][-1] == "pc06"
    assert manifest["training_summary"]["n_rollouts"] == model.training_summary_["n_rollouts"]
    for name in BUNDLE_FILES:
        data = (bundle / name).read_bytes()
        assert manifest["files"][name]["sha256"] == hashlib.sha256(data).hexdigest()
        assert manifest["files"][name]["bytes"] == len(data)


def test_bundle_holds_no_pickle(bundle):
    with zipfile.ZipFile(bundle / "risk_stream.npz") as z:
        assert all(n.endswith(".npy") for n in z.namelist())
    with np.load(bundle / "risk_stream.npz", allow_pickle=False) as arrays:
        assert all(arrays[k].dtype.kind in "fi" for k in arrays.files)
    for name in ("ood_binary.onnx", "ood_type.onnx", "risk.onnx"):
        graph = onnx.load_model(bundle / name)
        onnx.checker.check_model(graph, full_check=True)
        (inp,), (out,) = graph.graph.input, graph.graph.output
        assert inp.type.tensor_type.elem_type == onnx.TensorProto.DOUBLE
        assert out.type.tensor_type.elem_type == onnx.TensorProto.DOUBLE
    for path in bundle.iterdir():
        assert not path.read_bytes().startswith(b"\x80")  # a pickle stream's first byte


def _encoded_model(rollouts, encoding, **params):
    return VLAScope(n_components=6, type_encoding=encoding, **params).fit(
        [r for r in rollouts if r.task_id != 2]
    )


@pytest.fixture(scope="module")
def proba_model(rollouts):
    return _encoded_model(rollouts, "proba")


@pytest.fixture(scope="module")
def proba_bundle(proba_model, tmp_path_factory):
    return proba_model.export(tmp_path_factory.mktemp("bundle") / "proba")


@pytest.fixture(scope="module")
def joint_model(rollouts):
    return _encoded_model(rollouts, "joint")


@pytest.fixture(scope="module")
def joint_bundle(joint_model, tmp_path_factory):
    return joint_model.export(tmp_path_factory.mktemp("bundle") / "joint")


@pytest.fixture(scope="module")
def averaged_model(rollouts):
    """Joint, with the risk logit averaged over 3 and 6 principal components."""
    return _encoded_model(rollouts, "joint", averaged_components=(3,))


@pytest.fixture(scope="module")
def averaged_bundle(averaged_model, tmp_path_factory):
    return averaged_model.export(tmp_path_factory.mktemp("bundle") / "averaged")


@pytest.mark.parametrize("variant", ["onehot", "proba", "joint", "averaged"])
def test_session_sklearn_and_onnx_agree_on_held_out_rollouts(variant, request, held_out):
    prefix = "" if variant == "onehot" else f"{variant}_"
    model = request.getfixturevalue(prefix + "model")
    scorer = load(request.getfixturevalue(prefix + "bundle"))
    encoding = "joint" if variant == "averaged" else variant
    assert scorer.risk_params.layout.type_encoding == encoding
    assert (scorer.k_min, scorer.d_h, scorer.d_model) == (10, 32, 16)
    checked = 0
    for r in held_out:
        mine, theirs = model.characterize(r.z0), scorer.characterize(r.z0)
        assert abs(mine.score - theirs.score) < 1e-12 and mine.gate == theirs.gate
        assert mine.type == theirs.type
        np.testing.assert_allclose(
            list(mine.type_probs.values()), list(theirs.type_probs.values()), atol=1e-12
        )
        if not r.is_ood or r.T <= 10:
            continue
        session = scorer.session(theirs.type, type_probs=theirs.type_probs, ood_score=theirs.score)
        steps = zip(r.commands, r.representations, strict=True)
        streamed = np.array([session.update(c, h) for c, h in steps])[9:]
        features = model.risk_params_.features
        row = features.layout.type_row(theirs.type, theirs.type_probs, theirs.score)
        if encoding == "onehot":
            assert row.tolist() == [float(t == theirs.type) for t in SHIFT_TYPES]
        elif encoding == "proba":
            assert 0 < row.max() < 1 and abs(row.sum() - 1) < 1e-9
        else:  # p(type) * d(z0): sums to the OOD score
            assert 0 < row.max() < 1 and abs(row.sum() - theirs.score) < 1e-9
        raw = np.stack(
            [features.raw_row(row, r.commands[:k], r.representations) for k in range(10, r.T + 1)]
        )
        sklearn = model.risk_pipeline_.predict_proba(raw)[:, 1]
        graph = scorer.risk_from_features(raw)
        np.testing.assert_allclose(streamed, sklearn, rtol=0, atol=1e-9)
        np.testing.assert_allclose(graph, sklearn, rtol=0, atol=1e-9)
        whole = model.predict_risk(r)[9:-1]  # the characterizer's outputs by default
        np.testing.assert_allclose(whole, sklearn[:-1], rtol=0, atol=1e-9)
        checked += 1
    assert checked >= 10


def _rewrite_manifest(path, **changes):
    manifest = json.loads((path / "manifest.json").read_text())
    manifest.update(changes)
    (path / "manifest.json").write_text(json.dumps(manifest))


def test_load_refuses_a_modified_file(copy, bundle):
    data = bytearray((copy / "risk.onnx").read_bytes())
    data[-10] ^= 0xFF
    (copy / "risk.onnx").write_bytes(bytes(data))
    with pytest.raises(BundleError, match="risk.onnx: sha256 does not match the manifest"):
        load(copy)
    load(bundle)  # the original is untouched and still valid


def test_load_refuses_missing_and_malformed_bundles(copy, tmp_path):
    with pytest.raises(FileNotFoundError, match="not a directory"):
        load(tmp_path / "nowhere")
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileNotFoundError, match="not a vlascope bundle"):
        load(tmp_path / "empty")
    (copy / "ood_type.onnx").unlink()
    with pytest.raises(BundleError, match="ood_type.onnx: listed in the manifest but missing"):
        load(copy)
    _rewrite_manifest(copy, format_version=99)
    with pytest.raises(BundleError, match="format_version 99 is not supported"):
        load(copy)
    (copy / "manifest.json").write_text("{not json")
    with pytest.raises(BundleError, match="manifest.json: not valid JSON"):
        load(copy)


def test_load_refuses_streaming_arrays_of_another_model(copy, rollouts, tmp_path):
    other = VLAScope(n_components=6, C=0.1).fit([r for r in rollouts if r.task_id != 0])
    other_dir = other.export(tmp_path / "other")
    shutil.copy(other_dir / "risk_stream.npz", copy / "risk_stream.npz")
    manifest = json.loads((copy / "manifest.json").read_text())
    manifest["files"]["risk_stream.npz"]["sha256"] = hashlib.sha256(
        (copy / "risk_stream.npz").read_bytes()
    ).hexdigest()
    (copy / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(BundleError, match="risk_stream.npz: does not reproduce risk.onnx"):
        load(copy)


def test_extra_manifest_fields_and_metadata_are_kept(model, copy, tmp_path):
    _rewrite_manifest(copy, conformal={"alarm_threshold": 0.37})
    assert load(copy).manifest["conformal"] == {"alarm_threshold": 0.37}
    path = model.export(tmp_path / "meta", metadata={"note": "fold 3", "threshold": 0.4})
    assert load(path).manifest["metadata"] == {"note": "fold 3", "threshold": 0.4}


def test_numpy_typed_parameters_are_written_as_json(rollouts, tmp_path):
    model = VLAScope(
        n_components=np.int64(4),
        averaged_components=[np.int64(2)],
        type_gates={"language": np.float64(0.6)},
    ).fit([r for r in rollouts if r.task_id != 2])
    params = load(model.export(tmp_path / "b")).manifest["params"]
    assert params["n_components"] == 4 and params["averaged_components"] == [2]
    assert params["type_gates"] == {"language": 0.6}


def test_export_overwrites_atomically(model, bundle, tmp_path):
    path = model.export(tmp_path / "b")
    before = {p.name: p.read_bytes() for p in path.iterdir()}
    with pytest.raises(ValueError, match="metadata, alarm and agent must be JSON-serialisable"):
        model.export(path, metadata={"bad": object()})
    assert {p.name: p.read_bytes() for p in path.iterdir()} == before
    model.export(path)
    load(path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["b"]  # no temporary directory left
    (tmp_path / "file").write_text("x")
    with pytest.raises(ValueError, match="is not a directory"):
        model.export(tmp_path / "file")


def test_builtin_bundle(monkeypatch, bundle, tmp_path):
    monkeypatch.setattr(runtime, "BUILTIN_PATH", tmp_path / "builtin")
    with pytest.raises(FileNotFoundError, match="the built-in bundle is not installed"):
        load("builtin")
    shutil.copytree(bundle, tmp_path / "builtin")
    assert load("builtin").path == tmp_path / "builtin"


def test_scorer_rejects_bad_input(bundle):
    scorer = load(bundle)
    with pytest.raises(ValueError, match=r"z0 must have shape \(32,\)"):
        scorer.characterize(np.zeros(31))
    with pytest.raises(ValueError, match="unknown shift type"):
        scorer.session("snow")
    with pytest.raises(ValueError, match=r"features must have shape \(n, 53\)"):
        scorer.risk_from_features(np.zeros((2, 52)))
    with pytest.raises(ValueError, match=r"z0 batch must have shape \(n, 32\)"):
        scorer.predict_ood(np.zeros(32))


def test_docstring_examples():
    assert doctest.testmod(runtime).failed == 0
