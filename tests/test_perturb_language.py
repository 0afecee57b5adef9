"""The language rewriting engine: meaning kept, enough variety, levels by departure."""

from __future__ import annotations

import numpy as np
import pytest

from vlascope_gym.envs.tasks import LIBERO_SPATIAL_TASKS
from vlascope_gym.perturb import lexicon as lx
from vlascope_gym.perturb.language import REWRITE_CHARSET, choose_rewrite
from vlascope_gym.perturb.levels import LANGUAGE_LEVELS, LEVELS
from vlascope_gym.perturb.rewrite import (
    KINDS,
    TaskMeaning,
    departure,
    interpret,
    rewrite_pool,
)

INSTRUCTIONS = [t.instruction for t in LIBERO_SPATIAL_TASKS]


def test_the_ten_instructions_parse_to_their_meaning():
    meanings = [interpret(text) for text in INSTRUCTIONS]
    assert meanings[0] == TaskMeaning("between", ("plate", "ramekin"))
    assert meanings[2] == TaskMeaning("table_center", ())
    assert meanings[4] == TaskMeaning("in", ("top_drawer", "wooden_cabinet"))
    assert meanings[8] == TaskMeaning("next_to", ("plate",))
    assert len(set(meanings)) == 10  # ten different tasks, ten different meanings


@pytest.mark.parametrize("task", range(10))
def test_every_rewrite_keeps_the_task(task):
    original = INSTRUCTIONS[task]
    pool = rewrite_pool(original)
    assert len({r.text for r in pool}) >= 30
    meaning = interpret(original)
    changed = [r.text for r in pool if interpret(r.text) != meaning]
    assert not changed, changed[:3]
    assert all(set(r.text) <= REWRITE_CHARSET for r in pool)
    assert {k for r in pool for k in r.kinds} == set(KINDS)


def test_interpret_tells_tasks_apart():
    # The check above could not fail if interpret ignored the relation or the objects.
    assert interpret(INSTRUCTIONS[8]) != interpret(INSTRUCTIONS[8].replace("next to", "on"))
    swapped = INSTRUCTIONS[1].replace("ramekin", "cookie box")
    assert interpret(swapped) == interpret(INSTRUCTIONS[6])
    assert interpret("pick up the black bowl and place it on the plate") is None


def test_no_surface_form_names_two_concepts():
    owners: dict[str, str] = {}
    for key, concept in lx.OBJECTS.items():
        for form in concept.forms:
            assert owners.setdefault(form, key) == key, f"{form!r} is {owners[form]} and {key}"
    words_of = {k: {w for f in c.forms for w in f.split()} for k, c in lx.OBJECTS.items()}
    # The head nouns that could make a reader confuse two objects stay with one of them.
    for noun in ("dish", "vessel", "cup", "appliance", "drawer", "box", "bowl"):
        assert sum(noun in ws for ws in words_of.values()) == 1, noun


def _relation_reworded_nouns_kept(instruction: str, text: str) -> bool:
    """The source relation in other words, every object named as LIBERO names it."""
    source = instruction[len("pick up the black bowl ") : -len(" and place it on the plate")]
    meaning = interpret(instruction)
    keys = (meaning.target, *meaning.refs, meaning.goal)
    return f"bowl {source}" not in text and all(
        f"the {lx.OBJECTS[k].canonical}" in text for k in keys
    )


def test_rewrites_reword_the_relation_with_the_nouns_kept():
    # Real paraphrase sets are full of these; before the relative clauses and "from"
    # prepositions they were 2 % of the pool.
    for instruction in INSTRUCTIONS:
        pool = rewrite_pool(instruction)
        share = np.mean([_relation_reworded_nouns_kept(instruction, r.text) for r in pool])
        assert share >= 0.15, (instruction, share)
    texts = [r.text for t in INSTRUCTIONS for r in rewrite_pool(t)]
    for phrase in (
        "bowl from the top drawer of the wooden cabinet",
        "bowl adjacent to the",
        "bowl in the middle of the table",
        "bowl that sits",
        "bowl from between the plate and the ramekin",
    ):
        assert any(phrase in t for t in texts), phrase


def test_the_scripted_agent_does_not_read_the_new_relations():
    # Its parser knows LIBERO's words only, so a reworded relation is a real shift for it.
    from vlascope_gym.agents.scripted.instruction import parse_instruction

    reworded = (
        "pick up the black bowl from the top drawer of the wooden cabinet and place it on the plate"
    )
    assert interpret(reworded) == interpret(INSTRUCTIONS[4])
    assert parse_instruction(reworded).confidence < 1.0
    assert parse_instruction(INSTRUCTIONS[4]).confidence == 1.0


@pytest.mark.parametrize("task", [0, 4, 9])
def test_every_level_has_rewrites_inside_its_band(task):
    pool = rewrite_pool(INSTRUCTIONS[task])
    for level in LEVELS:
        lo, hi = LANGUAGE_LEVELS[level]
        band = [r for r in pool if lo <= r.departure < hi or (hi >= 1 and r.departure >= lo)]
        assert len(band) >= 10, (level, len(band))
        chosen = choose_rewrite(INSTRUCTIONS[task], level, 0.5)
        assert lo <= chosen.departure <= hi


def test_departure_grows_with_the_level():
    mean = [
        np.mean([choose_rewrite(t, lv, u).departure for t in INSTRUCTIONS for u in (0.1, 0.5, 0.9)])
        for lv in LEVELS
    ]
    assert all(a < b for a, b in zip(mean, mean[1:], strict=False)), mean


def test_the_pool_is_deterministic():
    first = rewrite_pool(INSTRUCTIONS[3])
    rewrite_pool.cache_clear()
    assert rewrite_pool(INSTRUCTIONS[3]) == first


def test_departure():
    assert departure("pick up the bowl", "pick up the bowl") == 0.0
    assert departure("a b c d", "w x y z") == 1.0
    assert 0 < departure("pick up the bowl", "please pick up the bowl") < 0.2


def test_instructions_outside_the_template_get_frames_and_verb_synonyms():
    pool = rewrite_pool("lift the red cube")
    assert len(pool) >= 30
    assert all("red cube" in r.text for r in pool)
    assert {k for r in pool for k in r.kinds} == {"synonym", "context", "polite"}
    with pytest.raises(ValueError, match="kinds"):
        choose_rewrite("lift the red cube", 3, 0.5, kinds=("functional",))


def test_bad_instruction():
    with pytest.raises(ValueError, match="non-empty string"):
        rewrite_pool("  ")
