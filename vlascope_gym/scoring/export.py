"""Writing a fitted :class:`~vlascope_gym.scoring.VLAScope` as a self-contained ONNX bundle.

A bundle is a directory with

* ``ood_binary.onnx``: input ``z0`` ``(n, 2 d_model)``, output ``ood_score`` ``(n,)``;
* ``ood_type.onnx``: input ``z0``, output ``type_probabilities`` ``(n, 7)`` in
  ``SHIFT_TYPES`` order;
* ``risk.onnx``: input ``features`` ``(n, 7 + 14 + d_h)`` = ``[one-hot type, action
  features, aggregated representation]``, output ``failure_risk`` ``(n,)``; the graph holds
  every preprocessing step (``S_h``, PCA, ``S_x``) and the classifier;
* ``risk_stream.npz``: the same risk model's fitted arrays (plain float arrays, read with
  ``allow_pickle=False``) for the O(1) streaming session, which cannot afford an ONNX
  call per step; :func:`vlascope_gym.scoring.load` checks them against ``risk.onnx``;
* ``manifest.json``: format version, dimensions, type order, feature order, ``k_min``,
  parameters, training summary, free-form ``metadata``, each file's sha256 and, when one
  was calibrated (``vlascope train``), the alarm under ``"alarm"`` (see
  :meth:`vlascope_gym.scoring.conformal.ConformalThreshold.to_manifest`).

The graphs are converted by skl2onnx in double precision (single precision cannot hold
the 1e-5 parity with scikit-learn over 4,096-dimensional dot products) and pass
``onnx.checker``. Nothing in a bundle is a pickle.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper
from skl2onnx import convert_sklearn, update_registered_converter
from skl2onnx.common.data_types import DoubleTensorType, guess_proto_type
from skl2onnx.operator_converters.scaler_op import convert_sklearn_scaler
from skl2onnx.shape_calculators.scaler import calculate_sklearn_scaler_output_shapes

from vlascope_gym.atomic import check_target, replace_directory
from vlascope_gym.scoring.characterizer import ConstantScaler, check_type_gates
from vlascope_gym.scoring.scaler import FastStandardScaler
from vlascope_gym.taxonomy import SHIFT_TYPES

FORMAT = "vlascope-bundle"
FORMAT_VERSION = 1
MANIFEST = "manifest.json"
OOD_BINARY, OOD_TYPE, RISK, RISK_STREAM = (
    "ood_binary.onnx",
    "ood_type.onnx",
    "risk.onnx",
    "risk_stream.npz",
)
BUNDLE_FILES = (OOD_BINARY, OOD_TYPE, RISK, RISK_STREAM)
GRAPHS = {
    OOD_BINARY: ("z0", "ood_score"),
    OOD_TYPE: ("z0", "type_probabilities"),
    RISK: ("features", "failure_risk"),
}
TARGET_OPSET = {"": 17, "ai.onnx.ml": 3}


def _convert_constant_scaler(scope, operator, container) -> None:
    factor = scope.get_unique_variable_name("factor")
    dtype = guess_proto_type(operator.inputs[0].type)
    container.add_initializer(factor, dtype, [], [float(operator.raw_operator.factor)])
    container.add_node(
        "Mul",
        [operator.inputs[0].full_name, factor],
        operator.outputs[0].full_name,
        name=scope.get_unique_operator_name("ConstantScaler"),
    )


# FastStandardScaler is a StandardScaler (same fitted attributes): StandardScaler's converter.
update_registered_converter(
    FastStandardScaler,
    "SklearnScaler",
    calculate_sklearn_scaler_output_shapes,
    convert_sklearn_scaler,
    options={"div": ["std", "div", "div_cast"]},
)
update_registered_converter(
    ConstantScaler,
    "VlascopeConstantScaler",
    calculate_sklearn_scaler_output_shapes,
    _convert_constant_scaler,
)


def _convert(pipeline, input_name: str, n_features: int, name: str) -> onnx.ModelProto:
    return convert_sklearn(
        pipeline,
        name=name,
        initial_types=[(input_name, DoubleTensorType([None, n_features]))],
        options={id(pipeline[-1]): {"zipmap": False}},
        target_opset=TARGET_OPSET,
    )


def _select_output(
    model: onnx.ModelProto, name: str, *, column: int | None = None, matrix=None
) -> onnx.ModelProto:
    """Make ``name`` the single output: ``probabilities[:, column]`` or ``probabilities @ M``.

    Nodes that only fed the dropped outputs (the predicted label) are removed.
    """
    graph = model.graph
    if column is not None:
        index = numpy_helper.from_array(np.array(column, dtype=np.int64), f"{name}_column")
        graph.initializer.append(index)
        graph.node.append(
            helper.make_node("Gather", ["probabilities", index.name], [name], axis=1, name=name)
        )
        shape = [None]
    else:
        m = numpy_helper.from_array(np.asarray(matrix, dtype=np.float64), f"{name}_order")
        graph.initializer.append(m)
        graph.node.append(helper.make_node("MatMul", ["probabilities", m.name], [name], name=name))
        shape = [None, m.dims[1]]
    del graph.output[:]
    graph.output.append(helper.make_tensor_value_info(name, TensorProto.DOUBLE, shape))
    needed, kept = {name}, []
    for node in reversed(list(graph.node)):
        if needed.intersection(node.output):
            kept.append(node)
            needed.update(node.input)
    del graph.node[:]
    graph.node.extend(reversed(kept))
    initializers = [t for t in graph.initializer if t.name in needed]
    del graph.initializer[:]
    graph.initializer.extend(initializers)
    onnx.checker.check_model(model, full_check=True)
    return model


def build_graphs(model) -> dict[str, onnx.ModelProto]:
    """The three ONNX graphs of a fitted model, checked."""
    z_dim = model.z0_dim_
    binary = _select_output(
        _convert(model.ood_classifier_, "z0", z_dim, "vlascope_ood_binary"), "ood_score", column=1
    )
    order = np.zeros((len(model.type_classifier_.classes_), len(SHIFT_TYPES)))
    order[np.arange(len(order)), model.type_classifier_.classes_] = 1.0
    types = _select_output(
        _convert(model.type_classifier_, "z0", z_dim, "vlascope_ood_type"),
        "type_probabilities",
        matrix=order,
    )
    layout = model.risk_params_.layout
    risk = _select_output(
        _convert(model.risk_pipeline_, "features", layout.input_dim, "vlascope_risk"),
        "failure_risk",
        column=1,
    )
    return {OOD_BINARY: binary, OOD_TYPE: types, RISK: risk}


def _json_value(v):
    if isinstance(v, (tuple, list)):
        return [_json_value(x) for x in v]
    if isinstance(v, dict):
        return {k: _json_value(x) for k, x in v.items()}
    if isinstance(v, np.generic):
        return v.item()
    return v


def build_manifest(
    model, metadata: dict | None = None, alarm: dict | None = None, agent: dict | None = None
) -> dict:
    """The manifest of a fitted model's bundle, without the ``files`` entry."""
    from vlascope_gym import __version__ as version

    params = model.risk_params_
    layout = params.layout
    return {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "created_by": f"vlascope_gym {version}",
        "k_min": int(model.k_min),
        "dimensions": {
            "z0": int(model.z0_dim_),
            "d_model": int(model.d_model_),
            "d_h": int(model.d_h_),
            "risk_input": int(layout.input_dim),
            "risk_model_features": len(layout.names),
        },
        "shift_types": list(SHIFT_TYPES),
        "ood_threshold": float(model.ood_threshold),
        "type_gates": check_type_gates(model.type_gates_),
        "z0_layout": ["mean image tokens (d_model)", "mean text tokens (d_model)"],
        "risk_input_layout": layout.input_names(),
        "risk": params.config(),
        "graphs": {f: {"input": i, "output": o} for f, (i, o) in GRAPHS.items()},
        "params": {k: _json_value(v) for k, v in model.get_params().items()},
        "training_summary": model.training_summary_,
        "training_ranges": model.training_ranges_.to_dict(),
        "metadata": dict(metadata or {}),
        **({"alarm": dict(alarm)} if alarm is not None else {}),
        **({"agent": dict(agent)} if agent is not None else {}),
    }


def holds_bundle(path: Path) -> bool:
    """Whether directory ``path`` holds a bundle (its manifest says so), to be replaced."""
    try:
        manifest = json.loads((path / MANIFEST).read_text())
    except (OSError, ValueError, RecursionError):
        return False
    return isinstance(manifest, dict) and manifest.get("format") == FORMAT


def sha256_of(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def export_bundle(
    model,
    path: str | Path,
    *,
    metadata: dict | None = None,
    alarm: dict | None = None,
    agent: dict | None = None,
) -> Path:
    """Write ``model``'s bundle into directory ``path`` (created if needed) and return it.

    The bundle is written into a temporary sibling directory and swapped in for ``path``
    as a whole (:func:`vlascope_gym.atomic.replace_directory`): at every instant
    ``path`` is the old bundle or the new one, so a failed or killed export leaves the old
    one as it was. A ``path`` that is a non-empty directory not holding a bundle is refused.

    Args:
        metadata: JSON-serialisable extra fields, stored under ``manifest["metadata"]``
            (e.g. where the training data came from).
        alarm: the calibrated alarm, stored as ``manifest["alarm"]`` (read by
            ``RiskMonitorWrapper(alarm="conformal")``).
        agent: the identity of the agent whose rollouts the model was trained on
            (:func:`vlascope_gym.agents.base.agent_identity`), stored as
            ``manifest["agent"]``; ``RiskMonitorWrapper`` refuses an agent that differs.
    """
    path = Path(path)
    check_target(path, holds_bundle, "bundle")
    manifest = build_manifest(model, metadata, alarm, agent)
    try:
        json.dumps(manifest)
    except TypeError as err:
        # The model's parameters are made JSON-ready above; what is left is the caller's.
        raise ValueError(f"metadata, alarm and agent must be JSON-serialisable: {err}") from None
    graphs = build_graphs(model)

    def write(tmp: Path) -> None:
        for name, graph in graphs.items():
            onnx.save_model(graph, tmp / name)
        np.savez(tmp / RISK_STREAM, **model.risk_params_.arrays())
        manifest["files"] = {
            name: {"sha256": sha256_of(tmp / name), "bytes": (tmp / name).stat().st_size}
            for name in BUNDLE_FILES
        }
        (tmp / MANIFEST).write_text(json.dumps(manifest, indent=2) + "\n")

    def keep(p: Path) -> bool:  # a user's own files in the directory stay
        return p.name not in (*BUNDLE_FILES, MANIFEST)

    replace_directory(path, write, is_ours=holds_bundle, what="bundle", keep=keep)
    return path
