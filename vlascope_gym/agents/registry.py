"""Agents by name: the one factory that the CLI, collection, the demo and the examples use.

>>> from vlascope_gym import agents
>>> agents.available()
('scripted', 'oracle', 'openvla')
>>> agents.options("openvla")
('checkpoint', 'unnorm_key', 'trust_remote_code')

``agents.make(name, **config)`` builds one; ``agents.describe(name, **config)`` is what a
store's ``dataset.json`` (and a bundle's agent check) records for it, without building it.
An entry names its factory as ``"module:attribute"``, imported only when the agent is made,
so listing the agents imports neither torch nor the simulator.

Adding an agent: write its module (a class following :class:`~vlascope_gym.agents.VLAAgent`
and a factory), then ``agents.register("myvla", "mypackage.myvla:make", options=(...),
describe="mypackage.myvla:describe")``. ``vlascope collect --agent`` offers every agent
registered when the command's parser is built (the built-in ones below).
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

__all__ = [
    "AgentEntry",
    "available",
    "describe",
    "entry",
    "make",
    "options",
    "register",
    "select_options",
]


@dataclass(frozen=True)
class AgentEntry:
    """How to build and describe one agent.

    Attributes:
        name: the name ``make`` and ``--agent`` take.
        factory: ``factory(**config)`` returns the agent; a callable, or ``"module:attr"``.
        options: the config keys the factory takes (others are refused by name).
        required: the options without which it cannot be built (e.g. a checkpoint).
        per_env: the agent reads its env's simulator (the oracle): one agent per env,
            built with ``env=`` besides the options.
        describe: ``describe(**config)`` returns the JSON record of the agent a store
            keeps; a callable or ``"module:attr"``; by default ``{"name": name, **config}``.
    """

    name: str
    factory: Callable[..., Any] | str
    options: tuple[str, ...] = ()
    required: tuple[str, ...] = ()
    per_env: bool = False
    describe: Callable[..., dict] | str | None = None


_REGISTRY: dict[str, AgentEntry] = {}


def _resolve(target: Callable | str) -> Callable:
    if callable(target):
        return target
    module, _, attr = target.partition(":")
    return getattr(importlib.import_module(module), attr)


def register(
    name: str,
    factory: Callable[..., Any] | str,
    *,
    options: tuple[str, ...] = (),
    required: tuple[str, ...] = (),
    per_env: bool = False,
    describe: Callable[..., dict] | str | None = None,
) -> AgentEntry:
    """Register an agent under ``name`` (a name already taken is refused)."""
    if not isinstance(name, str) or not name.isidentifier():
        raise ValueError(f"an agent name must be an identifier like 'myvla', got {name!r}")
    if name in _REGISTRY:
        raise ValueError(f"an agent named {name!r} is already registered; pick another name")
    if not (callable(factory) or (isinstance(factory, str) and ":" in factory)):
        raise ValueError(f"factory must be a callable or 'module:attribute', got {factory!r}")
    unknown = sorted(set(required) - set(options))
    if unknown:
        raise ValueError(f"required options {unknown} of {name!r} are not among its options")
    e = AgentEntry(name, factory, tuple(options), tuple(required), per_env, describe)
    _REGISTRY[name] = e
    return e


def available() -> tuple[str, ...]:
    """The registered agent names, in registration order."""
    return tuple(_REGISTRY)


def entry(name: str) -> AgentEntry:
    """The registry entry of ``name``; a ValueError listing the names available."""
    try:
        return _REGISTRY[name]
    except (KeyError, TypeError):
        raise ValueError(
            f"no agent named {name!r}; the agents available are {', '.join(_REGISTRY)} "
            "(vlascope_gym.agents.register adds one)"
        ) from None


def options(name: str) -> tuple[str, ...]:
    """The config keys ``make(name, ...)`` takes."""
    return entry(name).options


def select_options(name: str, **given: Any) -> dict:
    """Of ``given`` (what a command has: a seed, a checkpoint, ...), the options agent
    ``name`` takes; ``make(name, **select_options(name, **given))`` then builds it."""
    return {k: v for k, v in given.items() if k in options(name)}


def _checked(name: str, config: dict) -> AgentEntry:
    e = entry(name)
    unknown = sorted(k for k in config if k not in e.options)
    if unknown:
        takes = ", ".join(e.options) or "no options"
        raise ValueError(f"agent {name!r} takes {takes}; got {', '.join(unknown)}")
    missing = [k for k in e.required if config.get(k) in (None, "")]
    if missing:
        raise ValueError(f"agent {name!r} needs {', '.join(missing)}")
    return e


def make(name: str, *, env: Any = None, **config: Any) -> Any:
    """Build the agent ``name`` with ``config`` (see :func:`options`); an agent that reads
    its env (``per_env``) also needs ``env``. Heavy imports (torch) happen here, not before.

    Raises:
        ValueError: an unknown name (the message lists the names available), an option
            the agent does not take, or a required one missing.
    """
    e = _checked(name, config)
    factory = _resolve(e.factory)
    if e.per_env:
        if env is None:
            raise ValueError(f"agent {name!r} reads its env's simulator: pass env=")
        return factory(env, **config)
    if env is not None:
        raise ValueError(f"agent {name!r} does not take an env; drop env=")
    return factory(**config)


def describe(name: str, **config: Any) -> dict:
    """The JSON record of agent ``name`` a store keeps (``dataset.json``'s ``agent``)."""
    e = _checked(name, config)
    if e.describe is None:
        return {"name": name, **config}
    return _resolve(e.describe)(**config)


# -- the built-in agents ------------------------------------------------------------------
# The factories import their agent's module when called: torch loads only for "openvla",
# the simulator only for "scripted" and "oracle".


def _describe_scripted(seed: int = 0) -> dict:
    from vlascope_gym.agents.scripted import ScriptedAgent

    return {**ScriptedAgent(seed=seed).identity, "seed": seed}


def _make_openvla(
    checkpoint: str, unnorm_key: str = "libero_spatial", trust_remote_code: bool = False
) -> Any:
    from vlascope_gym import agents  # its lazy OpenVLAAgent names the missing extra

    return agents.OpenVLAAgent.from_pretrained(
        checkpoint, unnorm_key, trust_remote_code=trust_remote_code
    )


def _describe_openvla(
    checkpoint: str, unnorm_key: str = "libero_spatial", trust_remote_code: bool = False
) -> dict:
    return {
        "name": "openvla",
        "checkpoint": str(Path(checkpoint).resolve()),
        "unnorm_key": unnorm_key,
    }


register(
    "scripted",
    "vlascope_gym.agents.scripted:ScriptedAgent",
    options=("seed",),
    describe=_describe_scripted,
)
register(
    "oracle",
    "vlascope_gym.agents.oracle:OracleAgent",
    options=("gain",),
    per_env=True,
    describe="vlascope_gym.agents.oracle:oracle_identity",
)
register(
    "openvla",
    _make_openvla,
    options=("checkpoint", "unnorm_key", "trust_remote_code"),
    required=("checkpoint",),
    describe=_describe_openvla,
)
