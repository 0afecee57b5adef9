"""Loading an ONNX bundle and serving it: ``scoring.load(dir)`` -> :class:`Scorer`.

``load`` refuses a bundle that does not match its manifest: a missing or modified file
(sha256), an unknown format version, graphs whose inputs or outputs differ from the
manifest's dimensions, or streaming arrays that do not reproduce ``risk.onnx``. The
error is a :class:`BundleError` naming the file.

``scoring.load("builtin")`` loads the bundle shipped inside the package, at
``vlascope_gym/scoring/builtin/``.
"""

from __future__ import annotations

import warnings
import zipfile
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
from onnx.external_data_helper import uses_external_data
from scipy.special import expit

from vlascope_gym.scoring.bounds import TrainingRanges
from vlascope_gym.scoring.characterizer import Characterization, check_z0, check_z0_batch
from vlascope_gym.scoring.conformal import ConformalThreshold
from vlascope_gym.scoring.export import (
    BUNDLE_FILES,
    GRAPHS,
    MANIFEST,
    OOD_BINARY,
    OOD_TYPE,
    RISK,
    RISK_STREAM,
    sha256_of,
)
from vlascope_gym.scoring.manifest import BundleError, read_manifest
from vlascope_gym.scoring.risk import N_TYPES, RiskParameters
from vlascope_gym.scoring.session import RiskSession
from vlascope_gym.taxonomy import SHIFT_TYPES

BUILTIN = "builtin"
BUILTIN_PATH = Path(__file__).with_name("builtin")
_PROBE_TOLERANCE = 1e-9


def load(path: str | Path) -> Scorer:
    """Load and verify a bundle written by :meth:`VLAScope.export`.

    Args:
        path: the bundle directory, or ``"builtin"`` for the bundle shipped in the package.
            The name ``"builtin"`` always means the package's bundle, even where the
            working directory holds a ``builtin`` folder (a warning says so then): pass
            ``"./builtin"`` or a ``Path`` for that folder.

    Example:
        >>> import tempfile
        >>> from vlascope_gym import scoring
        >>> rollouts = scoring.make_synthetic_rollouts(n_tasks=3, n_id=4, n_ood=2,
        ...     d_model=8, d_h=16, budget=40, seed=0)
        >>> model = scoring.VLAScope(n_components=4).fit(rollouts)
        >>> scorer = scoring.load(model.export(tempfile.mkdtemp()))
        >>> ood = scorer.characterize(rollouts[9].z0)
        >>> session = scorer.session(ood.type)
        >>> r = rollouts[9]
        >>> risk = [session.update(c, h) for c, h in zip(r.commands, r.representations)][-1]
        >>> abs(risk - model.predict_risk(r, ood.type)[-1]) < 1e-9
        True
    """
    if isinstance(path, str) and path == BUILTIN:
        if Path(BUILTIN).is_dir():
            warnings.warn(
                f"scoring.load('builtin') loads the bundle shipped in the package "
                f"({BUILTIN_PATH}), not the folder {Path(BUILTIN).resolve()}; pass "
                "'./builtin' to load that one",
                stacklevel=2,
            )
        if not (BUILTIN_PATH / MANIFEST).is_file():
            raise FileNotFoundError(
                f"the built-in bundle is not installed: {BUILTIN_PATH / MANIFEST} does not "
                "exist yet; pass the directory of a bundle written by VLAScope.export"
            )
        path = BUILTIN_PATH
    return Scorer(path)


def _verify_files(path: Path, manifest: dict) -> None:
    files = manifest["files"]  # each entry's form was checked by read_manifest
    for name in BUNDLE_FILES:
        file = path / name
        if not file.is_file():
            raise BundleError(f"{name}: listed in the manifest but missing from {path}")
        if sha256_of(file) != files[name].get("sha256"):
            raise BundleError(
                f"{name}: sha256 does not match the manifest; the file was modified or "
                "comes from another bundle"
            )


def _tensors(graph: onnx.GraphProto):
    """Every tensor of a graph: initializers and node attributes, subgraphs included."""
    yield from graph.initializer
    for sparse in graph.sparse_initializer:
        yield sparse.values
    for node in graph.node:
        for attr in node.attribute:
            if attr.HasField("t"):
                yield attr.t
            yield from attr.tensors
            for sub in ([attr.g] if attr.HasField("g") else []) + list(attr.graphs):
                yield from _tensors(sub)


def _load_graph(path: Path, name: str, width: int, out_shape: tuple) -> ort.InferenceSession:
    try:
        # External data would be read from files the manifest does not hash: refused below.
        model = onnx.load_model(path / name, load_external_data=False)
    except Exception as err:  # onnx raises several unrelated types for a broken file
        raise BundleError(f"{name}: not a valid ONNX model ({err})") from None
    external = [t.name for t in _tensors(model.graph) if uses_external_data(t)]
    if external:
        raise BundleError(
            f"{name}: tensor {external[0]!r} keeps its data in an external file; a bundle "
            "graph must hold all its weights (VLAScope.export never writes external data)"
        )
    try:
        onnx.checker.check_model(model, full_check=True)
    except Exception as err:
        raise BundleError(f"{name}: not a valid ONNX model ({err})") from None
    in_name, out_name = GRAPHS[name]
    inputs, outputs = model.graph.input, model.graph.output
    if [i.name for i in inputs] != [in_name] or [o.name for o in outputs] != [out_name]:
        raise BundleError(f"{name}: expected input {in_name!r} and output {out_name!r}")
    dims = [d.dim_value for d in inputs[0].type.tensor_type.shape.dim]
    if dims[1:] != [width]:
        raise BundleError(f"{name}: input width {dims[1:]} differs from the manifest's {width}")
    out_dims = [d.dim_value for d in outputs[0].type.tensor_type.shape.dim][1:]
    if tuple(out_dims) != out_shape:
        raise BundleError(f"{name}: output shape {out_dims} differs from {list(out_shape)}")
    options = ort.SessionOptions()
    options.intra_op_num_threads = 1
    options.inter_op_num_threads = 1
    return ort.InferenceSession(
        model.SerializeToString(), options, providers=["CPUExecutionProvider"]
    )


def _stream_shapes(manifest: dict) -> dict[str, tuple[int, ...]]:
    """The shape of each ``risk_stream.npz`` member, from the (validated) manifest."""
    risk = manifest["risk"]
    n, d_h = manifest["dimensions"]["risk_model_features"], risk["d_h"]
    shapes = {"x_mean": (n,), "x_scale": (n,), "coef": (n,), "intercept": (1,)}
    if risk["use_representation"]:
        shapes.update(
            rep_mean=(d_h,),
            rep_scale=(d_h,),
            pca_mean=(d_h,),
            pca_components=(risk["n_components"], d_h),
        )
    return shapes


_NPY_HEADERS = {
    (1, 0): np.lib.format.read_array_header_1_0,
    (2, 0): np.lib.format.read_array_header_2_0,
}


def _check_stream_members(file: Path, shapes: dict[str, tuple[int, ...]]) -> None:
    """Read only the ``.npy`` headers: a member's size is known before it is decompressed."""
    with zipfile.ZipFile(file) as z:
        names = sorted(z.namelist())
        expected = sorted(f"{k}.npy" for k in shapes)
        if names != expected:
            raise BundleError(f"{RISK_STREAM}: holds {names}, expected {expected}")
        for name, shape in shapes.items():
            with z.open(f"{name}.npy") as f:
                version = np.lib.format.read_magic(f)
                read_header = _NPY_HEADERS.get(version)
                if read_header is None:
                    raise BundleError(f"{RISK_STREAM}: {name} has .npy version {version}")
                got, _, dtype = read_header(f)
            if got != shape or dtype != np.dtype("<f8"):
                raise BundleError(
                    f"{RISK_STREAM}: {name} is {dtype} {got}, expected float64 {shape}"
                )


def _load_stream(path: Path, manifest: dict) -> RiskParameters:
    file = path / RISK_STREAM
    try:
        _check_stream_members(file, _stream_shapes(manifest))
        with np.load(file, allow_pickle=False) as arrays:
            loaded = dict(arrays)
            params = RiskParameters.from_arrays(manifest["risk"], loaded)
    except (KeyError, ValueError, OSError, zipfile.BadZipFile, EOFError) as err:
        if isinstance(err, BundleError):
            raise
        raise BundleError(f"{RISK_STREAM}: unreadable or incomplete ({err})") from None
    for name, a in loaded.items():
        if not np.isfinite(a).all():
            raise BundleError(f"{RISK_STREAM}: {name} must be finite")
    lay = params.layout
    n = len(lay.names)
    if any(len(a) != n for a in (params.x_mean, params.x_scale, params.coef)):
        raise BundleError(f"{RISK_STREAM}: arrays do not match the {n} model features")
    if lay.use_representation and params.features.projection.components.shape != (
        lay.n_components,
        lay.d_h,
    ):
        raise BundleError(f"{RISK_STREAM}: pca_components must be ({lay.n_components}, {lay.d_h})")
    return params


class Scorer:
    """A verified bundle, serving Module 1 and per-rollout risk sessions.

    It follows :class:`~vlascope_gym.scoring.ScorerLike`, the contract
    ``RiskMonitorWrapper`` relies on.

    Attributes:
        path: the bundle directory.
        manifest: the parsed ``manifest.json`` (unknown fields are kept).
        risk_params: the streaming form of the risk model.
        alarm: the bundle's fitted :class:`~vlascope_gym.scoring.conformal.
            ConformalThreshold` (``manifest["alarm"]``, written by ``vlascope train``), or
            None when it has none.
        agent_record: the identity of the agent whose rollouts trained the bundle
            (``manifest["agent"]``), or None.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.manifest = read_manifest(self.path)
        _verify_files(self.path, self.manifest)
        dims = self.manifest["dimensions"]  # types and ranges checked by read_manifest
        self.z0_dim = dims["z0"]
        self.d_model = dims["d_model"]
        self.d_h = dims["d_h"]
        risk_width = dims["risk_input"]
        self.k_min = self.manifest["k_min"]
        self.ood_threshold = float(self.manifest["ood_threshold"])
        # Bundles written before type gates have none: d(z0) alone, as they were fitted.
        self.type_gates = dict(self.manifest.get("type_gates", {}))
        self.training_ranges = TrainingRanges.from_dict(self.manifest["training_ranges"])
        self._binary = _load_graph(self.path, OOD_BINARY, self.z0_dim, ())
        self._types = _load_graph(self.path, OOD_TYPE, self.z0_dim, (len(SHIFT_TYPES),))
        self._risk = _load_graph(self.path, RISK, risk_width, ())
        self.risk_params = _load_stream(self.path, self.manifest)
        if self.risk_params.d_h != self.d_h or self.risk_params.k_min != self.k_min:
            raise BundleError(f"{RISK_STREAM}: d_h / k_min differ from the manifest")
        self._probe()
        # The entry's form was checked by read_manifest; from_manifest parses it.
        entry = self.manifest.get("alarm")
        self.alarm = (
            None
            if entry is None
            else ConformalThreshold.from_manifest(entry, k_min=self.k_min, where=str(self.path))
        )
        record = self.manifest.get("agent")
        self.agent_record = dict(record) if isinstance(record, dict) else None

    def _probe(self) -> None:
        """Check that the streaming arrays and ``risk.onnx`` are the same model."""
        rng = np.random.default_rng(0)
        p = self.risk_params
        raw = np.zeros((N_TYPES, p.layout.input_dim))
        raw[np.arange(N_TYPES), np.arange(N_TYPES)] = 1.0
        raw[:, N_TYPES : N_TYPES + 14] = rng.uniform(0.0, 0.5, (N_TYPES, 14))
        if p.layout.use_representation:
            proj = p.features.projection
            raw[:, N_TYPES + 14 :] = proj.mean + 0.1 * proj.scale * rng.standard_normal(
                (N_TYPES, p.d_h)
            )
        expected = expit(p.logits(p.features.from_raw(raw)))
        got = self.risk_from_features(raw)
        if not np.allclose(got, expected, rtol=0.0, atol=_PROBE_TOLERANCE):
            raise BundleError(
                f"{RISK_STREAM}: does not reproduce {RISK} (max difference "
                f"{np.abs(got - expected).max():.3g}); the bundle mixes two models"
            )

    def predict_ood(self, Z0) -> np.ndarray:
        """OOD scores of an ``(n, z0_dim)`` batch, through ``ood_binary.onnx``."""
        Z = check_z0_batch(Z0, self.z0_dim, self.training_ranges)
        return self._binary.run(None, {"z0": Z})[0]

    def predict_type_proba(self, Z0) -> np.ndarray:
        """``(n, 7)`` type probabilities, through ``ood_type.onnx``."""
        Z = check_z0_batch(Z0, self.z0_dim, self.training_ranges)
        return self._types.run(None, {"z0": Z})[0]

    def characterize(self, z0) -> Characterization:
        """Module 1 on one rollout's ``z0``: ``.score``, ``.type``, ``.type_probs``, ``.gate``."""
        Z = check_z0(z0, self.z0_dim, self.training_ranges)[None]
        return Characterization.from_outputs(
            self.predict_ood(Z)[0],
            self.predict_type_proba(Z)[0],
            self.ood_threshold,
            self.type_gates,
        )

    def session(self, ood_type: str | None, type_probs=None, ood_score=None) -> RiskSession:
        """A fresh streaming session for one rollout of predicted type ``ood_type``
        (``type_probs``, ``ood_score``: the characterization's probabilities and OOD score,
        read by a bundle fitted with ``type_encoding="proba"`` or ``"joint"``); ``ood_type``
        may be the :class:`Characterization` itself."""
        return RiskSession(self.risk_params, ood_type, self.training_ranges, type_probs, ood_score)

    def risk_from_features(self, raw) -> np.ndarray:
        """Failure risks of raw input rows ``[type block (7), actions (14), aggregate (d_h)]``,
        through ``risk.onnx``."""
        X = np.asarray(raw, dtype=np.float64)
        width = self.risk_params.layout.input_dim
        if X.ndim != 2 or X.shape[1] != width:
            raise ValueError(f"features must have shape (n, {width}), got {X.shape}")
        if not np.isfinite(X).all():
            raise ValueError("features must be finite")
        return self._risk.run(None, {"features": X})[0]

    def recompute_risk(
        self, ood_type: str | None, commands, representations, type_probs=None, ood_score=None
    ) -> float:
        """The risk at ``k = len(commands)`` recomputed from scratch through ``risk.onnx``."""
        type_row = self.risk_params.layout.type_row(ood_type, type_probs, ood_score)
        row = self.risk_params.features.raw_row(type_row, commands, representations)
        return float(self.risk_from_features(row[None])[0])

    def __repr__(self) -> str:
        return (
            f"Scorer({str(self.path)!r}, z0_dim={self.z0_dim}, d_h={self.d_h}, k_min={self.k_min})"
        )
