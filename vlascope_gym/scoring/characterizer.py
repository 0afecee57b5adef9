"""The OOD characterizer (the paper's Module 1): ID/OOD score, shift type and gate from ``z0``.

``z0 = [mean image tokens, mean text tokens]`` (``2 * d_model``). Two separately trained
logistic regressions read it:

* the binary classifier leaves the image half unstandardised and standardises the text half
  then multiplies it by ``text_weight`` (0.005); LIBLINEAR, ``C = 1``, tol ``1e-4``, 4,000
  iterations, class-balanced; trained on in-distribution and OOD rollouts; its OOD-class
  probability is the OOD score ``d(z0)``;
* the type classifier standardises ``z0`` and uses L-BFGS with 3,000 iterations,
  class-balanced; trained on OOD rollouts only.

The gate admits a rollout to the risk predictor when ``d(z0) > threshold`` (0.5), or,
beyond the paper, when the type classifier's probability of a shift type exceeds that type's
*type gate* (``type_gates={"language": 0.5}``). The binary classifier all but ignores the
text half, so without a type gate a language shift never opens the gate. The type
classifier has seen only its training tasks' instructions, though, so a new task's own
wording can look reworded to it: a type gate's in-distribution false positives are to be
measured on held-out tasks (on the 1,000-rollout scripted benchmark, a language gate at 0.5
admitted 92 % of language shifts and 29 % of in-distribution rollouts).
Both are scikit-learn pipelines, so their preprocessing travels with them into ONNX.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from sklearn.base import BaseEstimator, TransformerMixin
from sklearn.compose import ColumnTransformer
from sklearn.linear_model import LogisticRegression
from sklearn.pipeline import Pipeline
from sklearn.preprocessing import StandardScaler
from sklearn.utils.validation import check_is_fitted, validate_data

from vlascope_gym.scoring.bounds import TrainingRanges
from vlascope_gym.taxonomy import SHIFT_TYPES

Z0_PARTS: tuple[str, ...] = ("image", "text")


class ConstantScaler(TransformerMixin, BaseEstimator):
    """Multiply every feature by a fixed ``factor`` (nothing is learned).

    The binary characterizer weights the standardised text half of ``z0`` by 0.005 with
    it; :mod:`vlascope_gym.scoring.export` registers its ONNX converter (one ``Mul``).

    Example:
        >>> import numpy as np
        >>> ConstantScaler(0.5).fit_transform(np.array([[2.0, 4.0]])).tolist()
        [[1.0, 2.0]]
    """

    def __init__(self, factor: float = 1.0) -> None:
        self.factor = factor

    def fit(self, X, y=None):
        validate_data(self, X, reset=True)
        return self

    def transform(self, X):
        check_is_fitted(self, "n_features_in_")
        return validate_data(self, X, reset=False) * float(self.factor)


def check_type_gates(type_gates) -> dict[str, float]:
    """Validate the ``type_gates`` parameter: None, or a mapping of shift types (of
    :data:`SHIFT_TYPES`) to probability thresholds in [0, 1]; returned as a plain dict in
    :data:`SHIFT_TYPES` order."""
    if type_gates is None:
        return {}
    if not isinstance(type_gates, Mapping):
        raise ValueError(
            f"type_gates must be None or a mapping of shift type to threshold, e.g. "
            f"{{'language': 0.5}}; got {type_gates!r}"
        )
    unknown = [t for t in type_gates if t not in SHIFT_TYPES]
    if unknown:
        raise ValueError(
            f"type_gates names unknown shift types {unknown}; use some of {list(SHIFT_TYPES)}"
        )
    out = {}
    for t in SHIFT_TYPES:
        if t not in type_gates:
            continue
        v = type_gates[t]
        if isinstance(v, bool) or not isinstance(v, (int, float, np.number)) or not 0 <= v <= 1:
            raise ValueError(f"type_gates[{t!r}] must be a probability in [0, 1], got {v!r}")
        out[t] = float(v)
    return out


def check_type_gate_fpr(fpr) -> float | None:
    """Validate the ``type_gate_fpr`` parameter: None, or a fraction in (0, 1)."""
    if fpr is None:
        return None
    if isinstance(fpr, bool) or not isinstance(fpr, (int, float, np.number)) or not 0 < fpr < 1:
        raise ValueError(
            f"type_gate_fpr must be None or a fraction in (0, 1), e.g. 0.1 (the share of "
            f"in-distribution inputs the type gates together may admit); got {fpr!r}"
        )
    return float(fpr)


def calibrate_type_gates(id_probs: np.ndarray, fpr: float) -> dict[str, float]:
    """One type gate per shift type from the type probabilities of in-distribution inputs
    (``(n, 7)``, :data:`SHIFT_TYPES` order; the type classifier never trained on them).

    Each type's threshold is the split-conformal ``1 - fpr / 7`` quantile of its column (the
    ``ceil((n + 1)(1 - fpr / 7))``-th smallest value; 1.0, a gate that never opens, when
    ``n`` is too small for that level), so that each gate admits an exchangeable
    in-distribution input with probability at most ``fpr / 7`` and the seven together at
    most ``fpr``.
    """
    probs = np.asarray(id_probs, dtype=np.float64)
    n = len(probs)
    rank = math.ceil((n + 1) * (1.0 - fpr / len(SHIFT_TYPES)))
    gates = {}
    for j, t in enumerate(SHIFT_TYPES):
        gates[t] = 1.0 if rank > n else float(np.sort(probs[:, j])[rank - 1])
    return gates


def gate_opens(score: float, probs, threshold: float, type_gates: Mapping[str, float]) -> bool:
    """The gate: ``score > threshold``, or a type's probability above its type gate."""
    if score > threshold:
        return True
    return any(probs[SHIFT_TYPES.index(t)] > v for t, v in type_gates.items())


def check_z0_parts(parts) -> tuple[str, ...]:
    """Validate the ``ood_inputs`` parameter: a non-empty subset of ``("image", "text")``."""
    parts = tuple(parts)
    if not parts or any(p not in Z0_PARTS for p in parts) or len(set(parts)) != len(parts):
        raise ValueError(f"ood_inputs must be a non-empty subset of {Z0_PARTS}, got {parts!r}")
    return tuple(p for p in Z0_PARTS if p in parts)


def _half(part: str, d_model: int) -> slice:
    return slice(0, d_model) if part == "image" else slice(d_model, 2 * d_model)


def make_binary_classifier(
    d_model: int,
    *,
    parts=Z0_PARTS,
    text_weight: float = 0.005,
    C: float = 1.0,
    tol: float = 1e-4,
    max_iter: int = 4000,
    random_state=None,
) -> Pipeline:
    """The unfitted ID/OOD pipeline: image passthrough, text standardised times weight."""
    columns = []
    for part in check_z0_parts(parts):
        if part == "image":
            columns.append(("image", "passthrough", _half(part, d_model)))
        else:
            text = Pipeline([("scale", StandardScaler()), ("weight", ConstantScaler(text_weight))])
            columns.append(("text", text, _half(part, d_model)))
    clf = LogisticRegression(
        C=C,
        solver="liblinear",
        tol=tol,
        max_iter=max_iter,
        class_weight="balanced",
        random_state=random_state,
    )
    return Pipeline([("inputs", ColumnTransformer(columns)), ("classifier", clf)])


def make_type_classifier(
    d_model: int,
    *,
    parts=Z0_PARTS,
    C: float = 1.0,
    tol: float = 1e-4,
    max_iter: int = 3000,
) -> Pipeline:
    """The unfitted shift-type pipeline: the retained halves, standardised, L-BFGS."""
    columns = [(p, "passthrough", _half(p, d_model)) for p in check_z0_parts(parts)]
    clf = LogisticRegression(
        C=C, solver="lbfgs", tol=tol, max_iter=max_iter, class_weight="balanced"
    )
    return Pipeline(
        [("inputs", ColumnTransformer(columns)), ("scale", StandardScaler()), ("classifier", clf)]
    )


def type_indices(types) -> np.ndarray:
    """Shift-type names to their indices in :data:`SHIFT_TYPES` (the classifiers' labels)."""
    return np.array([SHIFT_TYPES.index(t) for t in types], dtype=np.int64)


def type_probabilities(classifier: Pipeline, Z: np.ndarray) -> np.ndarray:
    """``(n, 7)`` probabilities in :data:`SHIFT_TYPES` order; 0 for types never trained on."""
    proba = classifier.predict_proba(Z)
    out = np.zeros((len(Z), len(SHIFT_TYPES)))
    out[:, classifier.classes_] = proba
    return out


@dataclass(frozen=True)
class Characterization:
    """What Module 1 says about one rollout's initial input.

    Attributes:
        score: OOD score ``d(z0)`` in [0, 1].
        type: the predicted shift type (argmax of ``type_probs``), always one of
            :data:`SHIFT_TYPES`, also when the gate is closed.
        type_probs: probability of each shift type, in :data:`SHIFT_TYPES` order.
        gate: whether the risk predictor is enabled: ``score > threshold``, or a type's
            probability above its type gate (:func:`gate_opens`).
    """

    score: float
    type: str
    type_probs: dict[str, float]
    gate: bool

    @classmethod
    def from_outputs(
        cls,
        score: float,
        probs: np.ndarray,
        threshold: float,
        type_gates: Mapping[str, float] | None = None,
    ) -> Characterization:
        probs = np.asarray(probs, dtype=np.float64)
        return cls(
            score=float(score),
            type=SHIFT_TYPES[int(np.argmax(probs))],
            type_probs={t: float(p) for t, p in zip(SHIFT_TYPES, probs, strict=True)},
            gate=gate_opens(float(score), probs, threshold, type_gates or {}),
        )

    def to_dict(self) -> dict:
        return {
            "score": self.score,
            "type": self.type,
            "type_probs": dict(self.type_probs),
            "gate": self.gate,
        }


def check_z0(z0, dim: int, ranges: TrainingRanges | None = None) -> np.ndarray:
    """``z0`` as a float64 ``(dim,)`` array, or a ValueError naming the expected shape.

    With ``ranges``, an element far outside the training range is refused too (see
    :mod:`vlascope_gym.scoring.bounds`).
    """
    z = np.asarray(z0, dtype=np.float64)
    if z.shape != (dim,):
        raise ValueError(
            f"z0 must have shape ({dim},) [mean image tokens, mean text tokens], got {z.shape}"
        )
    if not np.isfinite(z).all():
        bad = int(np.flatnonzero(~np.isfinite(z))[0])
        raise ValueError(f"z0 must be finite; element {bad} is {z[bad]}")
    if ranges is not None:
        ranges.check_z0(z)
    return z


def check_z0_batch(Z0, dim: int, ranges: TrainingRanges | None = None) -> np.ndarray:
    """``Z0`` as a float64 ``(n, dim)`` batch, or a ValueError naming the expected shape.

    The batch form of :func:`check_z0`, shared by the fitted model and the loaded bundle.
    """
    Z = np.asarray(Z0, dtype=np.float64)
    if Z.ndim != 2 or Z.shape[1] != dim:
        raise ValueError(f"z0 batch must have shape (n, {dim}), got {Z.shape}")
    if not np.isfinite(Z).all():
        raise ValueError("z0 batch must be finite")
    if ranges is not None:
        ranges.check_z0(Z)
    return Z
