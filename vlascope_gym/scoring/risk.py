"""The failure-risk predictor (the paper's Module 2): feature layout, fitting, folded form.

Raw input at prefix ``k`` (the layout of ``risk.onnx``'s ``features`` input, also when a
model leaves a group out): ``[one-hot predicted type (7), action features (14), aggregated
representation (d_h)]``. The fitted scikit-learn pipeline is

``ColumnTransformer(type passthrough, kept action columns passthrough,
representation -> FastStandardScaler -> PCA(n_components))`` -> ``FastStandardScaler`` (weighted)
-> ``LogisticRegression`` (L2, L-BFGS, ``C = 1``, 3,000 iterations),

i.e. the paper's ``x_k = [e(c), s_k, r_k]`` (53 dimensions with every group) followed by
``S_x`` and the shared classifier. The representation transform is fitted on up to
``pca_prefixes`` (8) evenly spaced eligible prefixes per training rollout; ``S_x`` and the
classifier on every prefix ``k = k_min .. T-1``, each weighted ``1 / (T - k_min)``.

Because ``S_h`` and the PCA are affine, ``r_k = A h̄_k - c`` with ``A = components / sigma_h``
(``n_components x d_h``); training and the streaming session use that to avoid ever forming a
``d_h``-dimensional mean per prefix. :class:`RiskParameters` holds the fitted numbers in
that folded form (plain arrays, saved as ``risk_stream.npz`` in a bundle).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from sklearn.compose import ColumnTransformer
from sklearn.decomposition import PCA
from sklearn.linear_model import LogisticRegression
from sklearn.pipeline import Pipeline

from vlascope_gym.scoring.aggregation import Aggregation
from vlascope_gym.scoring.features import (
    ACTION_FEATURE_GROUPS,
    ACTION_FEATURE_NAMES,
    N_ACTION_FEATURES,
    action_features,
)
from vlascope_gym.scoring.scaler import FastStandardScaler
from vlascope_gym.taxonomy import SHIFT_TYPES, check_shift_type

RISK_FEATURE_GROUPS: tuple[str, ...] = ("type", "actions", "representation")
N_TYPES = len(SHIFT_TYPES)
HEAD_DIM = N_TYPES + N_ACTION_FEATURES
"""Width of the raw input before the representation: one-hot type (7) + action features."""


TYPE_ENCODINGS: tuple[str, ...] = ("onehot", "proba", "joint")
"""How the predicted type enters the risk input: the paper's one-hot of the most probable
type; or, beyond the paper, the type classifier's seven probabilities (``"proba"``), which
carry how sure the characterizer is and so, in part, how strong the shift is; or those
probabilities times the OOD score ``d(z0)`` (``"joint"``: about ``p(OOD, type)``), so that
the further a rollout's start lies from the training distribution, the more its type
weighs. All three are constants of a rollout, folded into the session's offset."""


def check_ood_score(score) -> float:
    """Validate a characterization's OOD score ``d(z0)``: a finite number in [0, 1]."""
    try:
        value = float(score)
    except (TypeError, ValueError):
        raise ValueError(f"ood_score must be a number in [0, 1], got {score!r}") from None
    if not 0.0 <= value <= 1.0:  # False for NaN too
        raise ValueError(f"ood_score must be a number in [0, 1] (d(z0)), got {score!r}")
    return value


def check_type_encoding(encoding) -> str:
    """Validate ``type_encoding``: one of :data:`TYPE_ENCODINGS`."""
    if encoding not in TYPE_ENCODINGS:
        raise ValueError(f"type_encoding must be one of {TYPE_ENCODINGS}, got {encoding!r}")
    return encoding


def check_type_probs(type_probs) -> np.ndarray:
    """Validate a characterization's type probabilities: 7 finite values in [0, 1] that sum
    to 1 (within 1e-6), as a ``{type: p}`` mapping (``Characterization.type_probs``) or a
    sequence in :data:`SHIFT_TYPES` order; returned as a float64 array in that order."""
    if isinstance(type_probs, Mapping):
        if set(type_probs) != set(SHIFT_TYPES):
            raise ValueError(
                f"type_probs must map every shift type {SHIFT_TYPES} to its probability, got "
                f"keys {sorted(map(str, type_probs))}"
            )
        type_probs = [type_probs[t] for t in SHIFT_TYPES]
    try:
        p = np.asarray(type_probs, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(
            f"type_probs must be {N_TYPES} probabilities in SHIFT_TYPES order, got {type_probs!r}"
        ) from None
    if p.shape != (N_TYPES,):
        raise ValueError(
            f"type_probs must be {N_TYPES} probabilities in SHIFT_TYPES order, got shape {p.shape}"
        )
    if not np.isfinite(p).all() or (p < 0).any() or (p > 1).any() or abs(p.sum() - 1) > 1e-6:
        raise ValueError(
            f"type_probs must be probabilities (each in [0, 1], summing to 1), got "
            f"{np.round(p, 6).tolist()}"
        )
    return p


def check_feature_groups(features) -> tuple[str, ...]:
    """Validate the ``features`` parameter: a non-empty subset of :data:`RISK_FEATURE_GROUPS`
    (returned in that order)."""
    features = _distinct_subset("features", features, RISK_FEATURE_GROUPS)
    return tuple(f for f in RISK_FEATURE_GROUPS if f in features)


def check_action_groups(groups) -> tuple[str, ...]:
    """Validate ``action_groups``: a non-empty subset of :data:`ACTION_FEATURE_GROUPS`
    (returned in the order given)."""
    return _distinct_subset("action_groups", groups, tuple(ACTION_FEATURE_GROUPS))


def _distinct_subset(name: str, values, allowed: tuple[str, ...]) -> tuple[str, ...]:
    values = tuple(values)
    bad = [v for v in values if v not in allowed]
    if not values or bad or len(set(values)) != len(values):
        raise ValueError(f"{name} must be a non-empty subset of {allowed}, got {values!r}")
    return values


@dataclass(frozen=True)
class RiskLayout:
    """Which raw columns a risk model reads, and the names of its model-space features."""

    use_type: bool
    action_columns: tuple[int, ...]
    use_representation: bool
    d_h: int
    n_components: int
    type_encoding: str = "onehot"

    @classmethod
    def from_params(
        cls, features, action_groups, d_h: int, n_components: int, type_encoding: str = "onehot"
    ) -> RiskLayout:
        features = check_feature_groups(features)
        if "actions" in features:
            groups = check_action_groups(action_groups)
            cols = tuple(sorted({c for g in groups for c in ACTION_FEATURE_GROUPS[g]}))
        else:
            cols = ()
        return cls(
            "type" in features,
            cols,
            "representation" in features,
            d_h,
            n_components,
            check_type_encoding(type_encoding),
        )

    def type_row(self, ood_type: str | None, type_probs=None, ood_score=None) -> np.ndarray | None:
        """The type block of one rollout's input: the one-hot of ``ood_type``
        (``"onehot"``), the characterizer's probabilities ``type_probs`` (``"proba"``,
        checked by :func:`check_type_probs`) or those times ``ood_score`` (``"joint"``);
        None when the model reads no type."""
        if not self.use_type:
            return None
        if self.type_encoding != "onehot":
            joint = self.type_encoding == "joint"
            if type_probs is None or (joint and ood_score is None):
                needs = "type_probs and ood_score" if joint else "type_probs"
                raise ValueError(
                    f"this risk model reads the characterization (type_encoding="
                    f"{self.type_encoding!r}): pass {needs} (the characterization's 7 "
                    "probabilities in SHIFT_TYPES order, and its d(z0)), or the "
                    "Characterization itself"
                )
            probs = check_type_probs(type_probs)
            return probs * check_ood_score(ood_score) if joint else probs
        if ood_type is None:
            raise ValueError(
                f"this risk model uses the shift type: pass one of {', '.join(SHIFT_TYPES)}"
            )
        row = np.zeros(N_TYPES)
        row[SHIFT_TYPES.index(check_shift_type(ood_type))] = 1.0
        return row

    def type_rows(self, probs: np.ndarray, scores: np.ndarray | None = None) -> np.ndarray:
        """Training-side type blocks from ``(n, 7)`` type probabilities (and, for
        ``"joint"``, the ``(n,)`` OOD scores): one-hot of their argmax (``"onehot"``, the
        paper's predicted type), the probabilities, or their products with the scores."""
        probs = np.asarray(probs, dtype=np.float64)
        if self.type_encoding == "proba":
            return probs
        if self.type_encoding == "joint":
            scores = None if scores is None else np.asarray(scores, dtype=np.float64)
            if scores is None or scores.shape != probs.shape[:1] or np.isnan(scores).any():
                raise ValueError(
                    "type_encoding='joint' needs the held-out OOD score of every training "
                    "rollout (the characterizer computes them when a variant asks for them)"
                )
            return probs * scores[:, None]
        return np.eye(N_TYPES)[probs.argmax(axis=1)]

    @property
    def input_dim(self) -> int:
        return HEAD_DIM + self.d_h

    @property
    def names(self) -> list[str]:
        """Model-space feature names, in the order ``S_x`` and the classifier see them."""
        names = [f"type_{t}" for t in SHIFT_TYPES] if self.use_type else []
        names += [ACTION_FEATURE_NAMES[c] for c in self.action_columns]
        if self.use_representation:
            names += [f"pc{j + 1:02d}" for j in range(self.n_components)]
        return names

    def columns_with_components(self, n: int) -> list[int]:
        """The model-space columns of every group but the representation, and of its first
        ``n`` principal components."""
        if not self.use_representation or not 1 <= n <= self.n_components:
            raise ValueError(
                f"a layout with {self.n_components} principal components has no first {n}"
            )
        return list(range(len(self.names) - self.n_components + n))

    def input_names(self) -> dict[str, list[str] | str]:
        """The raw input layout (what ``risk.onnx`` reads), group by group."""
        return {
            "type": [f"type_{t}" for t in SHIFT_TYPES],
            "actions": list(ACTION_FEATURE_NAMES),
            "representation": f"aggregated representation, {self.d_h} values",
        }

    def column_transformer(self, random_state, copy: bool = True) -> ColumnTransformer:
        """The unfitted first stage of the pipeline; ``copy=False`` lets ``S_h`` and the
        PCA standardise and centre the matrix they are fitted on in place."""
        parts = []
        if self.use_type:
            parts.append(("type", "passthrough", list(range(N_TYPES))))
        if self.action_columns:
            parts.append(("actions", "passthrough", [N_TYPES + c for c in self.action_columns]))
        if self.use_representation:
            rep = Pipeline(
                [
                    ("scale", FastStandardScaler(copy=copy)),
                    (
                        "pca",
                        PCA(n_components=self.n_components, random_state=random_state, copy=copy),
                    ),
                ]
            )
            parts.append(("representation", rep, slice(HEAD_DIM, HEAD_DIM + self.d_h)))
        return ColumnTransformer(parts, remainder="drop")

    def model_features(
        self, type_row: np.ndarray | None, actions: np.ndarray, reps: np.ndarray | None
    ) -> np.ndarray:
        """Model-space rows ``x_k`` from the type block (:meth:`type_row`), per-prefix
        action features and projected reps."""
        blocks = []
        if self.use_type:
            blocks.append(
                np.broadcast_to(np.asarray(type_row, dtype=np.float64), (len(actions), N_TYPES))
            )
        if self.action_columns:
            blocks.append(actions[:, list(self.action_columns)])
        if self.use_representation:
            blocks.append(reps)
        return np.hstack(blocks)


def pca_prefixes(T: int, k_min: int, n: int) -> np.ndarray:
    """Up to ``n`` evenly spaced eligible prefixes ``k in [k_min, T-1]``.

    The paper says "up to eight evenly spaced eligible prefixes"; we take
    ``unique(round(linspace(k_min, T - 1, min(n, T - k_min))))``, which is every eligible
    prefix when there are at most ``n`` and always includes both ends.
    """
    count = min(n, T - k_min)
    if count <= 0:
        return np.zeros(0, dtype=np.int64)
    return np.unique(np.round(np.linspace(k_min, T - 1, count)).astype(np.int64))


def fit_risk_classifier(
    X: np.ndarray,
    y: np.ndarray,
    weights: np.ndarray,
    *,
    C: float,
    tol: float,
    max_iter: int,
    overwrite: bool = False,
    averaged_columns: Sequence[Sequence[int]] = (),
) -> tuple[FastStandardScaler, LogisticRegression]:
    """``S_x`` and the logistic regression, both fitted with the prefix weights.

    ``overwrite=True`` standardises ``X`` in place (a caller's scratch matrix of every
    training prefix: one copy fewer); the returned scaler copies either way.

    With ``averaged_columns``, one more logistic regression is fitted on each of these
    column subsets of the standardised ``X``, and the returned classifier's logit is the
    mean of all the logits. Every logit is linear in the same standardised columns (a
    subset's scaler is the full one's, restricted: same rows, same weights), so the mean is
    one logistic regression, exactly: coefficients averaged with zeros where a subset does
    not read a column.
    """
    scale = FastStandardScaler(copy=not overwrite).fit(X, sample_weight=weights)
    clf = LogisticRegression(C=C, solver="lbfgs", tol=tol, max_iter=max_iter)
    Z = scale.transform(X)
    clf.fit(Z, y, sample_weight=weights)
    if averaged_columns:
        coef, intercept = clf.coef_.copy(), clf.intercept_.copy()
        for cols in averaged_columns:
            cols = np.asarray(cols, dtype=np.intp)
            sub = LogisticRegression(C=C, solver="lbfgs", tol=tol, max_iter=max_iter)
            sub.fit(Z[:, cols], y, sample_weight=weights)
            coef[:, cols] += sub.coef_
            intercept += sub.intercept_
        n = 1 + len(averaged_columns)
        clf.coef_, clf.intercept_ = coef / n, intercept / n
    return scale.set_params(copy=True), clf


@dataclass(frozen=True)
class RepresentationProjection:
    """The fitted ``r = P_32(S_h(h̄))`` written as one affine map ``r = A h̄ - c``."""

    mean: np.ndarray
    scale: np.ndarray
    pca_mean: np.ndarray
    components: np.ndarray

    def __post_init__(self) -> None:
        matrix = np.ascontiguousarray(self.components / self.scale)
        center = self.components @ (self.mean / self.scale + self.pca_mean)
        object.__setattr__(self, "matrix", matrix)
        object.__setattr__(self, "center", center)

    @classmethod
    def from_pipeline(cls, pipe: Pipeline) -> RepresentationProjection:
        """From a fitted ``Pipeline([("scale", StandardScaler), ("pca", PCA)])``."""
        s_h, pca = pipe.named_steps["scale"], pipe.named_steps["pca"]
        return cls(s_h.mean_, s_h.scale_, pca.mean_, pca.components_)

    def __call__(self, X: np.ndarray) -> np.ndarray:
        """``(n, d_h)`` aggregated representations to ``(n, n_components)``."""
        return np.asarray(X, dtype=np.float64) @ self.matrix.T - self.center


@dataclass(frozen=True)
class RiskFeatures:
    """How the model-space features ``x_k`` of a rollout are computed.

    Attributes:
        k_min: first scored step; the representation aggregate starts there.
        layout: the groups and columns in use.
        aggregation: how the representations from ``k_min`` through ``k`` are combined.
        projection: the fitted representation transform (None when unused or unfitted).
    """

    k_min: int
    layout: RiskLayout
    aggregation: Aggregation
    projection: RepresentationProjection | None = None

    def prefix_features(self, type_row: np.ndarray | None, actions: np.ndarray, H) -> np.ndarray:
        """``x_k`` of one rollout at every step ``k = k_min .. T`` (row ``k - k_min``).

        Args:
            type_row: the type block, :meth:`RiskLayout.type_row` (None without a type).
            actions: ``(T, 14)`` from ``action_feature_prefixes(commands)``.
            H: ``(T, d_h)`` representations; only read when the model uses them. Projected
                step by step before aggregating (the aggregations are linear).
        """
        P = self.project_steps(H, len(actions)) if self.layout.use_representation else None
        return self.from_projected_steps(type_row, actions, P)

    def project_steps(self, H, T: int) -> np.ndarray:
        """``A h_i`` for each step ``i = k_min .. T``: ``(T - k_min + 1, n_components)``."""
        return np.asarray(H[self.k_min - 1 : T], dtype=np.float64) @ self.projection.matrix.T

    def from_projected_steps(
        self, type_row: np.ndarray | None, actions: np.ndarray, P: np.ndarray | None
    ) -> np.ndarray:
        """:meth:`prefix_features` from :meth:`project_steps` already computed (``P`` is
        ignored, and may be None, when the model does not use the representation)."""
        T = len(actions)
        reps = None
        if self.layout.use_representation:
            reps = self.aggregation.prefixes(P) - self.projection.center
        return self.layout.model_features(type_row, actions[self.k_min - 1 : T], reps)

    def from_raw(self, raw: np.ndarray) -> np.ndarray:
        """Model-space rows from raw input rows (what ``risk.onnx`` computes before ``S_x``)."""
        raw = np.atleast_2d(np.asarray(raw, dtype=np.float64))
        lay = self.layout
        blocks = []
        if lay.use_type:
            blocks.append(raw[:, :N_TYPES])
        if lay.action_columns:
            blocks.append(raw[:, [N_TYPES + c for c in lay.action_columns]])
        if lay.use_representation:
            blocks.append(self.projection(raw[:, HEAD_DIM:]))
        return np.hstack(blocks)

    def raw_row(self, type_row: np.ndarray | None, commands, representations) -> np.ndarray:
        """The raw input row at ``k = len(commands)``, recomputed from scratch.

        This is what the paper's scorer does at every call: action features over actions
        ``1..k`` and the aggregate of the representations from ``k_min`` through ``k``.
        Returns ``(7 + 14 + d_h,)``: ``[type block, action features, aggregate]``.
        """
        k = len(commands)
        if k < self.k_min:
            raise ValueError(f"no risk before step k_min = {self.k_min}, got k = {k}")
        row = np.zeros(self.layout.input_dim)
        if type_row is not None:
            row[:N_TYPES] = type_row
        row[N_TYPES:HEAD_DIM] = action_features(commands)
        if self.layout.use_representation:
            row[HEAD_DIM:] = self.aggregation.of(np.asarray(representations)[self.k_min - 1 : k])
        return row


@dataclass(frozen=True)
class RiskParameters:
    """A fitted risk model: the feature definition plus ``S_x`` and the classifier.

    :meth:`folded` regroups Eq. (risk_score) for the streaming session:
    ``logit_k = type_offsets[c] + action_weights . s_k + u . agg_k - rep_offset`` with
    ``u = A^T rep_weights``; ``beta = w / sigma`` are the factors of Eq. (logit_difference).
    ``type_offsets = type_base + beta[:7]``: a type block ``t`` that is not a one-hot adds
    ``type_base + t . beta[:7]``.
    """

    features: RiskFeatures
    x_mean: np.ndarray
    x_scale: np.ndarray
    coef: np.ndarray
    intercept: float

    def __post_init__(self) -> None:
        lay, proj = self.features.layout, self.features.projection
        beta = self.coef / self.x_scale
        base = self.intercept - float(beta @ self.x_mean)
        type_offsets = np.full(N_TYPES, base)
        pos = 0
        if lay.use_type:
            type_offsets += beta[:N_TYPES]
            pos = N_TYPES
        action_weights = np.zeros(N_ACTION_FEATURES)
        n_act = len(lay.action_columns)
        action_weights[list(lay.action_columns)] = beta[pos : pos + n_act]
        rep_weights = beta[pos + n_act :]
        if lay.use_representation:
            u = np.ascontiguousarray(proj.matrix.T @ rep_weights)
            rep_offset = float(rep_weights @ proj.center)
        else:
            u, rep_offset = np.zeros(lay.d_h), 0.0
        for name, value in [
            ("beta", beta),
            ("type_offsets", type_offsets),
            ("type_base", base),
            ("action_weights", action_weights),
            ("rep_weights", rep_weights),
            ("u", u),
            ("rep_offset", rep_offset),
        ]:
            object.__setattr__(self, name, value)

    @property
    def k_min(self) -> int:
        return self.features.k_min

    @property
    def d_h(self) -> int:
        return self.features.layout.d_h

    @property
    def layout(self) -> RiskLayout:
        return self.features.layout

    @classmethod
    def from_pipeline(
        cls,
        pipeline: Pipeline,
        *,
        k_min: int,
        aggregation: Aggregation,
        type_encoding: str = "onehot",
    ) -> RiskParameters:
        """Read the numbers out of a fitted risk pipeline (see the module docstring)."""
        ct, scale, clf = (pipeline.named_steps[s] for s in ("features", "scale", "classifier"))
        fitted = {name: (t, cols) for name, t, cols in ct.transformers_}
        action_cols = ()
        if "actions" in fitted:
            action_cols = tuple(c - N_TYPES for c in fitted["actions"][1])
        projection, n_comp = None, 0
        if "representation" in fitted:
            projection = RepresentationProjection.from_pipeline(fitted["representation"][0])
            n_comp = len(projection.components)
        d_h = ct.n_features_in_ - HEAD_DIM
        layout = RiskLayout(
            "type" in fitted, action_cols, projection is not None, d_h, n_comp, type_encoding
        )
        return cls(
            RiskFeatures(k_min, layout, aggregation, projection),
            x_mean=scale.mean_,
            x_scale=scale.scale_,
            coef=clf.coef_[0],
            intercept=float(clf.intercept_[0]),
        )

    def logits(self, X: np.ndarray) -> np.ndarray:
        """Logits of model-space rows (``S_x`` then the linear classifier)."""
        return (X - self.x_mean) / self.x_scale @ self.coef + self.intercept

    def config(self) -> dict:
        """The non-array settings (stored in the manifest)."""
        lay = self.layout
        return {
            "k_min": self.k_min,
            "d_h": lay.d_h,
            "aggregation": self.features.aggregation.to_dict(),
            "use_type": lay.use_type,
            "action_columns": list(lay.action_columns),
            "use_representation": lay.use_representation,
            "n_components": lay.n_components,
            "type_encoding": lay.type_encoding,
            "model_features": lay.names,
        }

    def arrays(self) -> dict[str, np.ndarray]:
        """The fitted arrays, unfolded (what ``risk_stream.npz`` stores)."""
        out = {
            "x_mean": self.x_mean,
            "x_scale": self.x_scale,
            "coef": self.coef,
            "intercept": np.array([self.intercept]),
        }
        proj = self.features.projection
        if proj is not None:
            out.update(
                rep_mean=proj.mean,
                rep_scale=proj.scale,
                pca_mean=proj.pca_mean,
                pca_components=proj.components,
            )
        return out

    @classmethod
    def from_arrays(cls, config: dict, arrays) -> RiskParameters:
        """Inverse of :meth:`config` and :meth:`arrays`."""

        def get(name):
            return np.asarray(arrays[name], dtype=np.float64)

        projection = None
        if config["use_representation"]:
            projection = RepresentationProjection(
                get("rep_mean"), get("rep_scale"), get("pca_mean"), get("pca_components")
            )
        layout = RiskLayout(
            bool(config["use_type"]),
            tuple(int(c) for c in config["action_columns"]),
            bool(config["use_representation"]),
            int(config["d_h"]),
            int(config["n_components"]),
            # Bundles written before the option existed read the one-hot type.
            check_type_encoding(config.get("type_encoding", "onehot")),
        )
        features = RiskFeatures(
            int(config["k_min"]), layout, Aggregation(**config["aggregation"]), projection
        )
        return cls(features, get("x_mean"), get("x_scale"), get("coef"), float(get("intercept")[0]))
