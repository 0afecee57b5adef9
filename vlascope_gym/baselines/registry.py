"""The baselines by name (``vlascope evaluate --baselines actprobe,safe-mlp,...``).

Each entry says how to build an unfitted model from a candidate configuration, which
configurations the selection protocol tries, and what the model conditions on. Building
a neural baseline imports torch then, not when this module is imported.
"""

from __future__ import annotations

import importlib
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

SAFE_GRID: tuple[dict[str, float], ...] = tuple(
    {"lr": lr, "lam": lam} for lr in (1e-4, 3e-4, 1e-3) for lam in (1e-3, 1e-2, 1e-1, 1.0)
)
"""SAFE's selection grid: lr in {1e-4, 3e-4, 1e-3} x lambda in {1e-3, 1e-2, 1e-1, 1}."""

C_GRID: tuple[dict[str, float], ...] = tuple({"C": c} for c in (0.1, 1.0, 10.0))
"""The logistic context baselines' selection grid: C in {0.1, 1, 10}."""


@dataclass(frozen=True)
class BaselineSpec:
    """How the harness builds, selects and calls one baseline.

    Attributes:
        name: the command-line name.
        label: the name in tables and plots.
        target: ``"module:Class"`` of the estimator.
        grid: candidate configurations for the selection protocol (tried in order; the
            first of equally good ones wins).
        fixed: parameters every candidate gets.
        neural: trained by PyTorch (seeded; averaged over seeds; has an ``epochs`` budget).
        early_stopping: ``fit`` takes ``validation=`` and the refit reuses its best epoch.
        context: what the session needs at the start beyond the steps: ``"instruction"``,
            ``"type"`` (the predicted OOD type) or None.
    """

    name: str
    label: str
    target: str
    grid: tuple[dict[str, Any], ...] = ({},)
    fixed: Mapping[str, Any] | None = None
    neural: bool = False
    early_stopping: bool = False
    context: str | None = None

    @property
    def estimator_class(self) -> type:
        module, _, cls = self.target.partition(":")
        return getattr(importlib.import_module(module), cls)

    def build(self, params: Mapping[str, Any], *, seed: int = 0, epochs: int | None = None):
        """An unfitted estimator for one candidate ``params`` (plus seed and budget)."""
        kwargs = {**(self.fixed or {}), **params}
        if self.neural:
            kwargs["seed"] = seed
            if epochs is not None:
                kwargs["epochs"] = epochs
        return self.estimator_class(**kwargs)


BASELINES: dict[str, BaselineSpec] = {
    spec.name: spec
    for spec in (
        BaselineSpec(
            "actprobe",
            "ActProbe",
            "vlascope_gym.baselines.actprobe:ActProbe",
            neural=True,
            early_stopping=True,
            context="instruction",
        ),
        BaselineSpec(
            "safe-mlp", "SAFE-MLP", "vlascope_gym.baselines.safe:SafeMLP", SAFE_GRID, neural=True
        ),
        BaselineSpec(
            "safe-lstm",
            "SAFE-LSTM",
            "vlascope_gym.baselines.safe:SafeLSTM",
            SAFE_GRID,
            neural=True,
        ),
        BaselineSpec(
            "logistic-actions",
            "Logistic: actions",
            "vlascope_gym.baselines.logistic:ContextLogistic",
            C_GRID,
            fixed={"context": None},
        ),
        BaselineSpec(
            "logistic-instruction",
            "Logistic: actions + instruction",
            "vlascope_gym.baselines.logistic:ContextLogistic",
            C_GRID,
            fixed={"context": "instruction"},
            context="instruction",
        ),
        BaselineSpec(
            "logistic-type",
            "Logistic: actions + predicted type",
            "vlascope_gym.baselines.logistic:ContextLogistic",
            C_GRID,
            fixed={"context": "type"},
            context="type",
        ),
    )
}
"""Every baseline the harness knows, by command-line name."""

NEURAL_BASELINES: tuple[str, ...] = ("actprobe", "safe-mlp", "safe-lstm")
"""The paper's Table risk_baselines rows."""

CONTEXT_BASELINES: tuple[str, ...] = ("logistic-actions", "logistic-instruction", "logistic-type")
"""The paper's selected-C context comparison."""


def get_baseline(name: str) -> BaselineSpec:
    """The spec called ``name``, or a ValueError listing the known names."""
    try:
        return BASELINES[name]
    except KeyError:
        raise ValueError(
            f"unknown baseline {name!r}; expected one of {', '.join(BASELINES)}"
        ) from None


def parse_baselines(text: str) -> list[BaselineSpec]:
    """Specs from a comma-separated list such as ``"actprobe,safe-mlp"`` (``"all"``: all)."""
    names = [n.strip() for n in text.split(",") if n.strip()]
    if not names:
        raise ValueError(f"no baseline named in {text!r}; expected e.g. 'actprobe,safe-mlp'")
    if names == ["all"]:
        return list(BASELINES.values())
    seen: list[str] = []
    for n in names:
        get_baseline(n)
        if n not in seen:
            seen.append(n)
    return [BASELINES[n] for n in seen]
