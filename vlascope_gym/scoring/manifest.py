"""Reading a bundle's ``manifest.json`` without trusting it: every field's type and range.

A manifest is a file on disk, so anything in it may be wrong: a ``k_min`` of 0 (a division
by zero at the first update), a NaN ``ood_threshold`` (a gate closed forever), an alarm
over steps no rollout reaches, ``null`` where an object belongs, or JSON nested deeply
enough to exhaust the parser's recursion. :func:`read_manifest` refuses all of these
with a :class:`BundleError` that names the field and says what was expected. The fields
that restate one setting (``k_min``, the aggregation, the OOD threshold in ``params``)
must agree, so an edit of one of them is caught.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from vlascope_gym.scoring.aggregation import check_aggregation
from vlascope_gym.scoring.bounds import TrainingRanges
from vlascope_gym.scoring.characterizer import check_type_gate_fpr, check_type_gates
from vlascope_gym.scoring.conformal import alarm_problems
from vlascope_gym.scoring.export import BUNDLE_FILES, FORMAT, FORMAT_VERSION, MANIFEST
from vlascope_gym.scoring.features import N_ACTION_FEATURES
from vlascope_gym.scoring.risk import HEAD_DIM, TYPE_ENCODINGS
from vlascope_gym.taxonomy import SHIFT_TYPES

MAX_MANIFEST_BYTES = 1 << 20  # a real manifest is a few kB
MAX_K_MIN = 10_000


class BundleError(ValueError):
    """A bundle that is incomplete, modified or inconsistent; the message names the file."""


def _fail(field: str, value, expected: str):
    shown = repr(value)
    if len(shown) > 80:
        shown = shown[:77] + "..."
    raise BundleError(f"{MANIFEST}: {field} is {shown}, expected {expected}")


def _object(manifest: dict, field: str, *, required: bool = True) -> dict | None:
    value = manifest.get(field)
    if value is None and not required and field not in manifest:
        return None
    if not isinstance(value, dict):
        _fail(field, value, "an object" if field in manifest else "an object (it is missing)")
    return value


def _int(value, field: str, low: int, high: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        _fail(field, value, f"an integer >= {low}")
    if value < low or (high is not None and value > high):
        _fail(field, value, f"an integer in [{low}, {high}]" if high else f"an integer >= {low}")
    return value


def _number(value, field: str, low: float, high: float) -> float:
    ok = isinstance(value, (int, float)) and not isinstance(value, bool)
    if not ok or not math.isfinite(value) or not low <= value <= high:
        _fail(field, value, f"a number in [{low:g}, {high:g}]")
    return float(value)


def _bool(value, field: str) -> bool:
    if not isinstance(value, bool):
        _fail(field, value, "true or false")
    return value


def read_manifest(path: Path) -> dict:
    """Parse and validate ``path/manifest.json``; the parsed dict (unknown fields kept)."""
    if not path.is_dir():
        raise FileNotFoundError(f"no bundle at {path}: not a directory")
    file = path / MANIFEST
    if not file.is_file():
        raise FileNotFoundError(
            f"{file} not found: {path} is not a vlascope bundle (write one with VLAScope.export)"
        )
    size = file.stat().st_size
    if size > MAX_MANIFEST_BYTES:
        raise BundleError(f"{MANIFEST}: {size} bytes, expected at most {MAX_MANIFEST_BYTES}")
    try:
        manifest = json.loads(file.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise BundleError(f"{MANIFEST}: not valid JSON ({err})") from None
    except RecursionError:
        raise BundleError(f"{MANIFEST}: nested too deeply to be a bundle manifest") from None
    validate_manifest(manifest)
    return manifest


def validate_manifest(manifest) -> None:
    """Raise a :class:`BundleError` naming the first field of ``manifest`` that is wrong."""
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT:
        raise BundleError(f"{MANIFEST}: 'format' must be {FORMAT!r}")
    if manifest.get("format_version") != FORMAT_VERSION:
        raise BundleError(
            f"{MANIFEST}: format_version {manifest.get('format_version')!r} is not supported "
            f"(this vlascope_gym reads version {FORMAT_VERSION})"
        )
    for key in ("k_min", "dimensions", "shift_types", "risk", "files", "ood_threshold"):
        if key not in manifest:
            raise BundleError(f"{MANIFEST}: missing field {key!r}")
    if manifest["shift_types"] != list(SHIFT_TYPES):
        _fail("shift_types", manifest["shift_types"], f"this package's {list(SHIFT_TYPES)}")
    # k_min >= 2: the change features divide by k - 1.
    k_min = _int(manifest["k_min"], "k_min", 2, MAX_K_MIN)
    dims = _check_dimensions(manifest)
    _number(manifest["ood_threshold"], "ood_threshold", 0.0, 1.0)
    if "type_gates" in manifest:
        try:
            gates = check_type_gates(manifest["type_gates"])
        except ValueError as e:
            raise BundleError(f"{MANIFEST}: {e}") from None
        if gates != manifest["type_gates"]:
            _fail("type_gates", manifest["type_gates"], "shift types in SHIFT_TYPES order")
    _check_risk(manifest, k_min, dims)
    _check_files(manifest)
    for key in ("params", "training_summary", "metadata", "graphs"):
        _object(manifest, key, required=False)
    _check_restated(manifest, k_min)
    ranges = manifest.get("training_ranges")
    if "training_ranges" not in manifest:
        raise BundleError(
            f"{MANIFEST}: missing field 'training_ranges' (the input ranges the model was "
            "trained on, written by VLAScope.export): re-export the bundle with this version"
        )
    try:
        TrainingRanges.from_dict(ranges)
    except ValueError as err:
        raise BundleError(f"{MANIFEST}: training_ranges: {err}") from None
    if "alarm" in manifest:
        _check_alarm(manifest, k_min)


def _check_dimensions(manifest: dict) -> dict:
    dims = _object(manifest, "dimensions")
    out = {k: _int(dims.get(k), f"dimensions.{k}", 1) for k in ("z0", "d_model", "d_h")}
    if out["z0"] != 2 * out["d_model"]:
        _fail("dimensions.z0", out["z0"], f"2 x d_model = {2 * out['d_model']}")
    width = HEAD_DIM + out["d_h"]
    if _int(dims.get("risk_input"), "dimensions.risk_input", 1) != width:
        _fail("dimensions.risk_input", dims["risk_input"], f"7 + 14 + d_h = {width}")
    out["risk_input"] = width
    out["risk_model_features"] = _int(
        dims.get("risk_model_features"), "dimensions.risk_model_features", 1
    )
    return out


def _check_risk(manifest: dict, k_min: int, dims: dict) -> None:
    risk = _object(manifest, "risk")
    if _int(risk.get("k_min"), "risk.k_min", 2, MAX_K_MIN) != k_min:
        _fail("risk.k_min", risk["k_min"], f"the manifest's k_min {k_min}")
    if _int(risk.get("d_h"), "risk.d_h", 1) != dims["d_h"]:
        _fail("risk.d_h", risk["d_h"], f"dimensions.d_h = {dims['d_h']}")
    agg = risk.get("aggregation")
    if not isinstance(agg, dict) or set(agg) != {"kind", "ema_alpha", "window"}:
        _fail("risk.aggregation", agg, "an object with kind, ema_alpha and window")
    _number(agg["ema_alpha"], "risk.aggregation.ema_alpha", 1e-12, 1.0)
    _int(agg["window"], "risk.aggregation.window", 1)
    try:
        check_aggregation(agg["kind"], agg["ema_alpha"], agg["window"])
    except (ValueError, TypeError) as err:
        raise BundleError(f"{MANIFEST}: risk.aggregation: {err}") from None
    use_type = _bool(risk.get("use_type"), "risk.use_type")
    # Absent in bundles written before the option: they read the one-hot type.
    encoding = risk.get("type_encoding", "onehot")
    if encoding not in TYPE_ENCODINGS:
        _fail("risk.type_encoding", encoding, f"one of {list(TYPE_ENCODINGS)}")
    use_rep = _bool(risk.get("use_representation"), "risk.use_representation")
    cols = risk.get("action_columns")
    if (
        not isinstance(cols, list)
        or any(isinstance(c, bool) or not isinstance(c, int) for c in cols)
        or any(not 0 <= c < N_ACTION_FEATURES for c in cols)
        or len(set(cols)) != len(cols)
    ):
        _fail("risk.action_columns", cols, f"distinct integers in [0, {N_ACTION_FEATURES})")
    n_comp = _int(risk.get("n_components"), "risk.n_components", 0, dims["d_h"])
    if use_rep != (n_comp > 0):
        _fail("risk.n_components", n_comp, ">= 1 exactly when use_representation is true")
    n_features = (len(SHIFT_TYPES) if use_type else 0) + len(cols) + n_comp
    names = risk.get("model_features")
    if not isinstance(names, list) or len(names) != n_features:
        _fail("risk.model_features", names, f"a list of {n_features} names")
    if dims["risk_model_features"] != n_features:
        _fail("dimensions.risk_model_features", dims["risk_model_features"], str(n_features))


def _check_files(manifest: dict) -> None:
    files = _object(manifest, "files")
    for name in BUNDLE_FILES:
        entry = files.get(name)
        if entry is None and name not in files:
            raise BundleError(f"{MANIFEST}: no entry for {name} under 'files'")
        digest = entry.get("sha256") if isinstance(entry, dict) else None
        if not isinstance(digest, str) or len(digest) != 64:
            _fail(f"files.{name}", entry, 'an object {"sha256": <64 hex digits>, ...}')


def _check_restated(manifest: dict, k_min: int) -> None:
    """``params`` restates settings that live elsewhere in the manifest: they must agree."""
    params = manifest.get("params")
    if not isinstance(params, dict):
        return
    agg = manifest["risk"]["aggregation"]
    for key, value in (
        ("k_min", k_min),
        ("ood_threshold", manifest["ood_threshold"]),
        ("aggregation", agg["kind"]),
        ("ema_alpha", agg["ema_alpha"]),
        ("window", agg["window"]),
        ("type_encoding", manifest["risk"].get("type_encoding", "onehot")),
    ):
        if key in params and params[key] != value:
            _fail(f"params.{key}", params[key], f"{value!r}, as the manifest states elsewhere")
    if "type_gates" in params:  # None, {} and an unordered dict all state the same gates
        gates = manifest.get("type_gates", {})
        # Calibrated gates (type_gate_fpr) are fitted: the stated ones must be among them.
        calibrated = params.get("type_gate_fpr") is not None
        try:
            stated = check_type_gates(params["type_gates"])
            if calibrated:
                check_type_gate_fpr(params["type_gate_fpr"])
                same = all(gates.get(t) == v for t, v in stated.items())
            else:
                same = stated == gates
        except ValueError:
            same = False
        if not same:
            _fail("params.type_gates", params["type_gates"], f"{gates!r}, as 'type_gates' states")


def _longest_training_rollout(manifest: dict) -> int | None:
    summary = manifest.get("training_summary")
    length = summary.get("ood_length") if isinstance(summary, dict) else None
    if not isinstance(length, dict) or "max" not in length:
        return None
    return _int(length["max"], "training_summary.ood_length.max", 1)


def _check_alarm(manifest: dict, k_min: int) -> None:
    problems = alarm_problems(manifest["alarm"], k_min, _longest_training_rollout(manifest))
    if problems:
        raise BundleError(f"{MANIFEST}: 'alarm' is invalid: " + "; ".join(problems))
