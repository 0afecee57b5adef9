"""One streaming pass over a rollout collection, gathering what fitting needs more than once.

Rollout collections may be lazy (a ``Sequence`` whose items load from disk, or are
generated, on access). Fitting reads each rollout's ``d_h``-dimensional representations
twice: once here, to form the aggregates at the few prefixes that ``S_h`` and the PCA are
fitted on, and once per fitted model, to project every step. Everything else a fit or a
cross-validation needs (metadata, ``z0``, the per-prefix action features, those few
aggregates) is small enough to keep, and is kept here so that cross-validation folds reuse
it instead of reading the collection again.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np
from tqdm.auto import tqdm

from vlascope_gym.scoring.aggregation import Aggregation
from vlascope_gym.scoring.bounds import MAX_RANGE, TrainingRanges
from vlascope_gym.scoring.features import action_feature_prefixes
from vlascope_gym.scoring.pca_rows import PcaRows
from vlascope_gym.scoring.risk import pca_prefixes
from vlascope_gym.scoring.rollout import Rollout
from vlascope_gym.taxonomy import IN_DISTRIBUTION


def as_sequence(rollouts: Iterable[Rollout]) -> Sequence[Rollout]:
    """``rollouts`` itself if it is a Sequence (kept lazy), else a list of its items."""
    return rollouts if isinstance(rollouts, Sequence) else list(rollouts)


@dataclass
class PreparedRollouts:
    """Per-rollout quantities of a collection, gathered in one pass (see the module doc).

    Attributes:
        rollouts: the collection itself, for a later pass over the representations.
        z0: ``(n, z0_dim)``, in float32 when every rollout's ``z0`` is float32 or
            narrower (a store's float16 widens to float32 exactly), float64 otherwise;
            :meth:`z0_rows` gives the float64 rows the classifiers are fitted on.
        subsets: per aggregation asked for, the
            :class:`~vlascope_gym.scoring.pca_rows.PcaRows` of the aggregated
            representation of each OOD rollout (with ``pca_in_distribution``, each
            rollout) with ``T > k_min`` at its
            :func:`~vlascope_gym.scoring.risk.pca_prefixes` (no rows for the others).
            Several aggregations are gathered in the same pass, so that model variants
            cross-validated together read the collection once.
    """

    rollouts: Sequence[Rollout]
    ids: list[str]
    tasks: np.ndarray
    categories: np.ndarray
    levels: list
    success: np.ndarray
    lengths: np.ndarray
    z0: np.ndarray
    actions: list[np.ndarray]
    subsets: dict[Aggregation, PcaRows]
    d_h: int
    k_min: int
    n_pca_prefixes: int
    # Per rollout: command min / max (n, 7), and the min / max of the representations the
    # risk model reads (steps k_min .. T - 1 of the rollouts with PCA rows; NaN for the
    # others).
    command_range: np.ndarray | None = None
    representation_range: np.ndarray | None = None
    pca_in_distribution: bool = False

    def training_ranges(self, indices) -> TrainingRanges:
        """The input ranges a model fitted on rollouts ``indices`` was trained on."""
        idx = np.asarray(indices, dtype=np.int64)
        rep = self.representation_range[idx]
        rep = rep[np.isfinite(rep[:, 0])]
        # No representation read (a model without it): only the overflow bound applies.
        rep_lo, rep_hi = (rep[:, 0].min(), rep[:, 1].max()) if len(rep) else (-MAX_RANGE, MAX_RANGE)
        return TrainingRanges(
            tuple(self.command_range[idx, 0].min(axis=0).tolist()),
            tuple(self.command_range[idx, 1].max(axis=0).tolist()),
            float(rep_lo),
            float(rep_hi),
            float(self.z0[idx].min()),
            float(self.z0[idx].max()),
        )

    def __len__(self) -> int:
        return len(self.ids)

    @property
    def is_ood(self) -> np.ndarray:
        return self.categories != IN_DISTRIBUTION

    @property
    def failed(self) -> np.ndarray:
        return ~self.success

    @property
    def z0_dim(self) -> int:
        return self.z0.shape[1]

    def z0_rows(self, indices) -> np.ndarray:
        """``z0[indices]`` in float64 (what the characterizer's pipelines are fitted on
        and predict from), converted 1,024 rows at a time."""
        idx = np.asarray(indices, dtype=np.int64)
        out = np.empty((len(idx), self.z0.shape[1]))
        for start in range(0, len(idx), 1024):
            out[start : start + 1024] = self.z0[idx[start : start + 1024]]
        return out

    def subset(self, aggregation: Aggregation) -> PcaRows:
        """The PCA-fitting rows under ``aggregation`` (see ``subsets``)."""
        try:
            return self.subsets[aggregation]
        except KeyError:
            raise ValueError(
                f"these rollouts were prepared for aggregations {list(self.subsets)}, not "
                f"{aggregation}; prepare them with the model that is fitted on them"
            ) from None

    @classmethod
    def build(
        cls,
        rollouts: Iterable[Rollout],
        *,
        k_min: int,
        aggregations: Iterable[Aggregation] = (),
        n_pca_prefixes: int,
        pca_in_distribution: bool = False,
        progress: bool = False,
    ) -> PreparedRollouts:
        """Read every rollout once and keep what later stages need.

        Args:
            k_min: the first scored step.
            aggregations: the representation aggregations to form PCA-fitting rows for;
                empty when no model uses the representation.
            n_pca_prefixes: at most this many prefixes per OOD rollout for ``S_h``/PCA.
            pca_in_distribution: form those rows for the in-distribution rollouts too
                (for a model with ``risk_rollouts="all"``).

        Raises:
            ValueError: empty collection, duplicate ``rollout_id``, inconsistent ``z0`` or
                representation dimensions, an odd ``z0`` dimension, non-finite values.
        """
        seq = as_sequence(rollouts)
        if len(seq) == 0:
            raise ValueError("no rollouts: pass a non-empty sequence of scoring.Rollout")
        aggregations = tuple(dict.fromkeys(aggregations))
        ids, tasks, cats, levels, success, lengths = [], [], [], [], [], []
        z0 = None
        actions = []
        subsets: dict[Aggregation, PcaRows] = {}
        d_h = None
        command_range = np.empty((len(seq), 2, 7))
        representation_range = np.full((len(seq), 2), np.nan)
        for i in tqdm(range(len(seq)), desc="reading rollouts", disable=not progress):
            r = seq[i]
            if not isinstance(r, Rollout):
                raise TypeError(f"item {i} is a {type(r).__name__}, expected scoring.Rollout")
            if z0 is None:
                if r.z0.shape[0] % 2:
                    raise ValueError(
                        f"rollout {r.rollout_id}: z0 must be [image mean, text mean] of equal "
                        f"halves (even length), got {r.z0.shape[0]}"
                    )
                z0 = np.empty((len(seq), r.z0.shape[0]), dtype=np.float32)
                d_h = r.representations.shape[1]
                # "current" rows are single steps: exact in the representations' dtype
                narrow = r.representations.dtype
                if not (np.issubdtype(narrow, np.floating) and narrow.itemsize < 8):
                    narrow = np.float64
                subsets = {
                    a: PcaRows(len(seq), d_h, dtype=narrow if a.kind == "current" else np.float64)
                    for a in aggregations
                }
            _check_rollout(r, z0.shape[1], d_h)
            if not np.can_cast(r.z0.dtype, z0.dtype):  # once: float32 cannot hold it exactly
                wide = np.empty(z0.shape)
                wide[:i] = z0[:i]
                z0 = wide
            z0[i] = r.z0
            ids.append(r.rollout_id)
            tasks.append(r.task_id)
            cats.append(r.category)
            levels.append(r.level)
            success.append(r.success)
            lengths.append(r.T)
            acts = action_feature_prefixes(r.commands)
            command_range[i] = r.commands.min(axis=0), r.commands.max(axis=0)
            actions.append(acts)
            if aggregations and (r.is_ood or pca_in_distribution) and r.T > k_min:
                if not np.isfinite(r.representations).all():
                    raise ValueError(f"rollout {r.rollout_id}: representations must be finite")
                steps = pca_prefixes(r.T, k_min, n_pca_prefixes)
                H = np.asarray(r.representations[k_min - 1 : steps.max()], dtype=np.float64)
                representation_range[i] = H.min(), H.max()
                for aggregation, subset in subsets.items():
                    subset.append(i, aggregation.prefixes(H)[steps - k_min])
                del H
        for subset in subsets.values():
            subset.trim()
        if len(set(ids)) != len(ids):
            dup = next(x for x in ids if ids.count(x) > 1)
            raise ValueError(f"rollout_id must be unique; {dup!r} appears more than once")
        return cls(
            rollouts=seq,
            ids=ids,
            tasks=np.array(tasks, dtype=np.int64),
            categories=np.array(cats, dtype=object),
            levels=levels,
            success=np.array(success, dtype=bool),
            lengths=np.array(lengths, dtype=np.int64),
            z0=z0,
            actions=actions,
            subsets=subsets,
            d_h=int(d_h),
            k_min=int(k_min),
            n_pca_prefixes=int(n_pca_prefixes),
            command_range=command_range,
            representation_range=representation_range,
            pca_in_distribution=bool(pca_in_distribution),
        )


def _check_rollout(r: Rollout, z0_dim: int, d_h: int) -> None:
    if r.z0.shape != (z0_dim,):
        raise ValueError(
            f"rollout {r.rollout_id}: z0 must have shape ({z0_dim},) like the first rollout, "
            f"got {r.z0.shape}"
        )
    if r.representations.shape[1] != d_h:
        raise ValueError(
            f"rollout {r.rollout_id}: representations must be (T, {d_h}) like the first "
            f"rollout, got {r.representations.shape}"
        )
    if not np.isfinite(r.z0).all():
        raise ValueError(f"rollout {r.rollout_id}: z0 must be finite")
    if not np.isfinite(r.commands).all():
        raise ValueError(f"rollout {r.rollout_id}: commands must be finite")
    if r.T == 0:
        raise ValueError(f"rollout {r.rollout_id}: no executed actions (T = 0)")
