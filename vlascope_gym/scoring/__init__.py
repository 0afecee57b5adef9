"""Streaming scoring core: action features, the OOD characterizer, the risk predictor.

The contract callers rely on is :class:`ScorerLike` / :class:`SessionLike`
(:mod:`~vlascope_gym.scoring.contract`); the paper's method is in
:class:`VLAScope`, evaluation in :func:`cross_validate`, bundles in :func:`load`.
"""

from vlascope_gym.scoring.aggregation import AGGREGATIONS, Aggregation, CumulativeMean
from vlascope_gym.scoring.characterizer import Characterization
from vlascope_gym.scoring.conformal import ConformalThreshold
from vlascope_gym.scoring.contract import ScorerLike, SessionLike, as_scorer
from vlascope_gym.scoring.features import (
    ACTION_FEATURE_GROUPS,
    ACTION_FEATURE_NAMES,
    ActionFeatureStream,
    action_feature_prefixes,
    action_features,
)
from vlascope_gym.scoring.model import VLAScope
from vlascope_gym.scoring.rollout import Rollout
from vlascope_gym.scoring.runtime import BundleError, Scorer, load
from vlascope_gym.scoring.session import (
    CheckedStep,
    RiskContributions,
    RiskSession,
    SessionSnapshot,
)
from vlascope_gym.scoring.synthetic import SyntheticRollouts, make_synthetic_rollouts
from vlascope_gym.scoring.validation import CVReport, RolloutPrediction, cross_validate
from vlascope_gym.taxonomy import SHIFT_TYPES

__all__ = [
    "ACTION_FEATURE_GROUPS",
    "ACTION_FEATURE_NAMES",
    "AGGREGATIONS",
    "SHIFT_TYPES",
    "ActionFeatureStream",
    "BundleError",
    "Aggregation",
    "CVReport",
    "Characterization",
    "CheckedStep",
    "ConformalThreshold",
    "CumulativeMean",
    "RiskContributions",
    "RiskSession",
    "Rollout",
    "RolloutPrediction",
    "Scorer",
    "ScorerLike",
    "SessionLike",
    "SessionSnapshot",
    "SyntheticRollouts",
    "VLAScope",
    "action_feature_prefixes",
    "action_features",
    "as_scorer",
    "cross_validate",
    "load",
    "make_synthetic_rollouts",
]
