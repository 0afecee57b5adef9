"""Which of the bowls the agent sees the instruction means.

:func:`choose_target` applies the parsed relation (:mod:`.instruction`) to the perceived
scene (:mod:`.perception`):

- ``between`` A and B: the bowl nearest the midpoint of A and B;
- ``next_to`` X: the bowl standing on the table nearest X;
- ``on`` X: a bowl judged to stand on X, else the bowl nearest X;
- ``in`` the top drawer: a bowl judged to stand in the drawer, else the one nearest the
  cabinet that is not on its top;
- ``table_center``: the bowl on the table nearest the table's centre;
- ``near`` X (a partial reading): the bowl nearest X.

Distances are taken between the objects' estimated world positions (xy). When the relation
names an object the agent cannot see, or nothing was understood, it guesses among the bowls
with the episode's generator, as a policy that cannot ground an instruction still acts.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vlascope_gym.agents.scripted import prior
from vlascope_gym.agents.scripted.instruction import Instruction
from vlascope_gym.agents.scripted.perception import BowlDetection, SceneEstimate

__all__ = ["choose_target", "Grounding"]


@dataclass(frozen=True)
class Grounding:
    """The chosen bowl's index in ``scene.bowls`` (None without bowls) and how it was
    chosen: ``"relation"`` or ``"guess"``."""

    index: int | None
    how: str


def _nearest(bowls: list[BowlDetection], candidates: list[int], point: np.ndarray) -> int:
    return min(candidates, key=lambda i: float(np.linalg.norm(bowls[i].world[:2] - point[:2])))


def choose_target(
    instruction: Instruction, scene: SceneEstimate, rng: np.random.Generator
) -> Grounding:
    """The bowl the instruction asks for, among ``scene.bowls``."""
    bowls = scene.bowls
    if not bowls:
        return Grounding(None, "guess")
    everyone = list(range(len(bowls)))
    on_table = [i for i in everyone if bowls[i].support == "table"] or everyone

    def position(name: str) -> np.ndarray | None:
        if name == "drawer":
            name = "wooden_cabinet"
        blob = scene.object(name)
        return None if blob is None else blob.world

    relation, refs = instruction.relation, instruction.refs
    refs_seen = [position(r) for r in refs]
    if relation is None or any(p is None for p in refs_seen):
        return Grounding(int(rng.integers(len(bowls))), "guess")
    if relation == "between":
        return Grounding(_nearest(bowls, everyone, (refs_seen[0] + refs_seen[1]) / 2), "relation")
    if relation == "table_center":
        return Grounding(_nearest(bowls, on_table, prior.TABLE_CENTER), "relation")
    if relation == "next_to":
        return Grounding(_nearest(bowls, on_table, refs_seen[0]), "relation")
    if relation == "on":
        standing = [i for i in everyone if bowls[i].support == refs[0]] or everyone
        return Grounding(_nearest(bowls, standing, refs_seen[0]), "relation")
    if relation == "in":
        inside = [i for i in everyone if bowls[i].support == "drawer"]
        if not inside:
            inside = [i for i in everyone if bowls[i].support != "wooden_cabinet"] or everyone
        return Grounding(_nearest(bowls, inside, refs_seen[1]), "relation")
    return Grounding(_nearest(bowls, everyone, refs_seen[0]), "relation")  # "near"
