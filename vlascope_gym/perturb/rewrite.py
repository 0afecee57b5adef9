"""A deterministic, meaning-preserving instruction rewriter (the language shift's engine).

An instruction of the LIBERO-Spatial template ("pick up the black bowl <where> and place
it on the plate") is parsed into its meaning (:class:`TaskMeaning`: which relation
locates the target bowl, relative to which objects) and realised again with other words
from :mod:`vlascope_gym.perturb.lexicon`, in LIBERO-Plus's four kinds:

- ``"synonym"``: other words for the verbs, objects and relations;
- ``"functional"``: an object described by what it is or is for;
- ``"context"``: a reason or a moment added before or after the request;
- ``"polite"``: a polite or indirect request.

For each instruction, :func:`rewrite_pool` draws a fixed pool of candidates for every
combination of kinds from a generator seeded with constants and the instruction's CRC-32
(never Python's randomised ``hash``), so the pool is the same on every machine. Each
candidate's *departure* is ``1 - r`` where ``r`` is :class:`difflib.SequenceMatcher`'s
word-level similarity ratio to the original; the language levels are bands of departure
(:data:`vlascope_gym.perturb.language.LANGUAGE_LEVELS`), so a level says how far the wording
moves away, whatever kinds produced it.

Instructions outside the template (another suite, a user's own task) get only the kinds
that cannot change a task: polite frames, context, and whole-word verb synonyms.
"""

from __future__ import annotations

import difflib
import functools
import itertools
import re
import zlib
from dataclasses import dataclass

import numpy as np

from vlascope_gym.perturb import lexicon as lx

KINDS: tuple[str, ...] = ("synonym", "functional", "context", "polite")
"""The four kinds of rewrite, as LIBERO-Plus names them."""

_POOL_SALT = 0x1A6E  # fixed: changing it changes every pool
_DRAWS_PER_COMBINATION = 48

RELATION_ONLY_SHARE = 0.7
"""The share of synonym draws that reword only the source relation (and perhaps the verbs,
the conjunction, the goal's preposition), keeping every noun."""


@dataclass(frozen=True)
class TaskMeaning:
    """What a LIBERO-Spatial instruction asks: move ``target`` from ``relation(refs)`` to ``goal``.

    ``relation`` is one of ``"between"``, ``"next_to"``, ``"on"``, ``"in"``,
    ``"table_center"``; ``refs`` are the object keys of :data:`lexicon.OBJECTS` it relates
    to (``("top_drawer", "wooden_cabinet")`` for "in the top drawer of the wooden cabinet").
    """

    relation: str
    refs: tuple[str, ...]
    target: str = "black_bowl"
    goal: str = "plate"


@dataclass(frozen=True)
class Rewrite:
    """One rewritten instruction, the kinds that produced it and how far it departs."""

    text: str
    kinds: tuple[str, ...]
    departure: float


def words(text: str) -> list[str]:
    """The lower-cased words of ``text`` (punctuation dropped), as departure compares them."""
    return re.findall(r"[a-z0-9'-]+", text.lower())


def departure(original: str, rewritten: str) -> float:
    """``1 -`` the word-level similarity ratio of two instructions, in [0, 1]."""
    matcher = difflib.SequenceMatcher(None, words(original), words(rewritten), autojunk=False)
    return 1.0 - matcher.ratio()


# ----------------------------------------------------------------------------- parsing


def _alternatives(forms) -> str:
    """A regex alternation of ``forms``, longest first so that the longest phrase wins."""
    return "|".join(re.escape(f) for f in sorted(set(forms), key=len, reverse=True))


def _object_forms() -> dict[str, str]:
    return {form: key for key, concept in lx.OBJECTS.items() for form in concept.forms}


_OBJ = f"(?:{_alternatives(_object_forms())})"


def _source_patterns() -> list[tuple[str, re.Pattern]]:
    rel = {key: f"(?:{_alternatives(c.forms)})" for key, c in lx.RELATIONS.items()}
    center = _alternatives(lx.TABLE_CENTER.forms)
    return [
        ("between", re.compile(rf"{rel['between']} the ({_OBJ}) and the ({_OBJ})")),
        ("in", re.compile(rf"{rel['in']} the ({_OBJ}) of the ({_OBJ})")),
        ("next_to", re.compile(rf"{rel['next_to']} the ({_OBJ})")),
        ("on", re.compile(rf"{rel['on']} the ({_OBJ})")),
        ("in", re.compile(rf"{rel['in']} the ({_OBJ})")),
        ("table_center", re.compile(rf"(?:{center})")),
    ]


_SOURCES = _source_patterns()


def _core_patterns() -> list[re.Pattern]:
    def verbs(verb: lx.Verb) -> str:
        return _alternatives(f for pair in verb.forms for f in pair)

    goal_rel = _alternatives(lx.GOAL_RELATION.forms)
    conj = _alternatives(c.strip(" ,") for c in lx.CONJUNCTIONS)
    return [
        re.compile(
            rf"(?:{verbs(lx.PICK)}) the ({_OBJ}) (?P<src>.+?),? (?:{conj}) "
            rf"(?:{verbs(lx.PLACE)}) it (?:{goal_rel}) the ({_OBJ})"
        ),
        re.compile(
            rf"(?:{verbs(lx.MOVE)}) the ({_OBJ}) (?P<src>.+?) "
            rf"(?:{_alternatives(lx.MOVE_GOAL)}) the ({_OBJ})"
        ),
    ]


_CORES = _core_patterns()


def _frame_affixes() -> tuple[tuple[str, ...], tuple[str, ...]]:
    """Every frame's opening and closing text, longest first ("would you mind" before
    "would you")."""
    starts = {b.strip() for b, _, _ in lx.POLITE_FRAMES} | {p.strip() for p in lx.CONTEXT_PREFIXES}
    ends = {a.strip() for _, _, a in lx.POLITE_FRAMES} | {s.strip() for s in lx.CONTEXT_SUFFIXES}

    def longest_first(affixes: set[str]) -> tuple[str, ...]:
        return tuple(sorted(affixes - {""}, key=len, reverse=True))

    return longest_first(starts), longest_first(ends)


_STARTS, _ENDS = _frame_affixes()


def _strip_frames(text: str) -> str:
    """Remove the polite and context frames of :mod:`lexicon` from ``text``."""
    text = text.strip()
    changed = True
    while changed:
        changed = False
        start = next((a for a in _STARTS if text.startswith(a + " ")), None)
        if start is not None:
            text, changed = text[len(start) :].strip(), True
        end = next((a for a in _ENDS if text.endswith(a)), None)
        if end is not None:
            text, changed = text[: -len(end)].strip(" ,"), True
    return text


def _parse_source(phrase: str) -> TaskMeaning | None:
    forms = _object_forms()
    for relation, pattern in _SOURCES:
        match = pattern.fullmatch(phrase)
        if match:
            return TaskMeaning(relation, tuple(forms[g] for g in match.groups()))
    return None


def interpret(text: str) -> TaskMeaning | None:
    """The meaning of a LIBERO-Spatial instruction or any rewrite of one; ``None`` if neither.

    It reads every surface form of :mod:`lexicon` and strips the polite and context
    frames, so ``interpret(rewrite) == interpret(original)`` is the check that a rewrite
    kept the task.
    """
    core = _strip_frames(text)
    forms = _object_forms()
    for pattern in _CORES:
        match = pattern.fullmatch(core)
        if match is None:
            continue
        source = _parse_source(match.group("src"))
        if source is None:
            continue
        groups = match.groups()
        return TaskMeaning(source.relation, source.refs, forms[groups[0]], forms[groups[-1]])
    return None


# --------------------------------------------------------------------------- realising


@dataclass
class _Choices:
    """Every slot of one realisation; index 0 is always LIBERO's canonical wording."""

    objects: dict[str, str]
    relation: str
    goal_relation: str
    pick: int = 0
    place: int = 0
    conjunction: int = 0
    move: int | None = None  # one-verb structure ("move ... onto ...") when set
    move_goal: int = 0
    polite: int | None = None
    prefix: int | None = None
    suffix: int | None = None


def _canonical_choices(meaning: TaskMeaning) -> _Choices:
    keys = (meaning.target, *meaning.refs, meaning.goal)
    if meaning.relation == "table_center":
        relation = lx.TABLE_CENTER.canonical
    else:
        relation = lx.RELATIONS[meaning.relation].canonical
    return _Choices(
        objects={k: lx.OBJECTS[k].canonical for k in keys},
        relation=relation,
        goal_relation=lx.GOAL_RELATION.canonical,
    )


def _source_text(meaning: TaskMeaning, c: _Choices) -> str:
    o = c.objects
    if meaning.relation == "table_center":
        return c.relation
    if meaning.relation == "between":
        a, b = meaning.refs
        return f"{c.relation} the {o[a]} and the {o[b]}"
    if meaning.relation == "in" and len(meaning.refs) == 2:
        inner, outer = meaning.refs
        return f"{c.relation} the {o[inner]} of the {o[outer]}"
    return f"{c.relation} the {o[meaning.refs[0]]}"


def _realise(meaning: TaskMeaning, c: _Choices) -> str:
    form = 0
    before = after = ""
    if c.polite is not None:
        before, verb_form, after = lx.POLITE_FRAMES[c.polite]
        form = 1 if verb_form == "gerund" else 0
    source = _source_text(meaning, c)
    bowl, plate = c.objects[meaning.target], c.objects[meaning.goal]
    if c.move is not None:
        core = (
            f"{lx.MOVE.forms[c.move][form]} the {bowl} {source} "
            f"{lx.MOVE_GOAL[c.move_goal]} the {plate}"
        )
    else:
        core = (
            f"{lx.PICK.forms[c.pick][form]} the {bowl} {source}"
            f"{lx.CONJUNCTIONS[c.conjunction]}"
            f"{lx.PLACE.forms[c.place][form]} it {c.goal_relation} the {plate}"
        )
    if c.suffix is not None:
        core += lx.CONTEXT_SUFFIXES[c.suffix]
    text = before + core + after
    if c.prefix is not None:
        text = lx.CONTEXT_PREFIXES[c.prefix] + text
    return text


def _pick(rng: np.random.Generator, options) -> str:
    return options[int(rng.integers(len(options)))]


def _draw_synonyms(meaning: TaskMeaning, c: _Choices, rng: np.random.Generator) -> None:
    if rng.random() < RELATION_ONLY_SHARE:
        # The commonest paraphrase in real sets: the spatial relation reworded, the nouns
        # kept ("from the top drawer of ...", "the bowl that sits next to ..."); the verbs,
        # the conjunction and the goal's preposition may change with it.
        extra = [s for s in ("pick_place", "conjunction", "goal_relation") if rng.random() < 0.3]
        chosen = ["relation", *extra]
    else:
        slots = ["pick_place", "conjunction", "relation", "goal_relation", *c.objects]
        n = int(rng.integers(1, len(slots) + 1))
        chosen = rng.permutation(slots)[:n]
    for slot in chosen:
        if slot == "pick_place":
            if rng.random() < 0.3:
                c.move = int(rng.integers(len(lx.MOVE.forms)))
                c.move_goal = int(rng.integers(len(lx.MOVE_GOAL)))
            else:
                c.pick = int(rng.integers(1, len(lx.PICK.forms)))
                c.place = int(rng.integers(len(lx.PLACE.forms)))
        elif slot == "conjunction":
            c.conjunction = int(rng.integers(1, len(lx.CONJUNCTIONS)))
        elif slot == "relation":
            concept = (
                lx.TABLE_CENTER
                if meaning.relation == "table_center"
                else lx.RELATIONS[meaning.relation]
            )
            c.relation = _pick(rng, concept.synonyms)
        elif slot == "goal_relation":
            c.goal_relation = _pick(rng, lx.GOAL_RELATION.synonyms)
        elif lx.OBJECTS[slot].canonical == c.objects[slot]:
            c.objects[slot] = _pick(rng, lx.OBJECTS[slot].synonyms)


def _draw_functional(meaning: TaskMeaning, c: _Choices, rng: np.random.Generator) -> None:
    slots = list(c.objects)
    if meaning.relation == "table_center":
        slots.append("table_center")
    n = int(rng.integers(1, len(slots) + 1))
    for slot in rng.permutation(slots)[:n]:
        if slot == "table_center":
            c.relation = _pick(rng, lx.TABLE_CENTER.functional)
        else:
            c.objects[slot] = _pick(rng, lx.OBJECTS[slot].functional)


def _draw(meaning: TaskMeaning, kinds: tuple[str, ...], rng: np.random.Generator) -> str:
    c = _canonical_choices(meaning)
    if "synonym" in kinds:
        _draw_synonyms(meaning, c, rng)
    if "functional" in kinds:
        _draw_functional(meaning, c, rng)
    if "context" in kinds:
        if rng.random() < 0.6:
            c.prefix = int(rng.integers(len(lx.CONTEXT_PREFIXES)))
        else:
            c.suffix = int(rng.integers(len(lx.CONTEXT_SUFFIXES)))
    if "polite" in kinds:
        c.polite = int(rng.integers(len(lx.POLITE_FRAMES)))
    return _realise(meaning, c)


def _draw_generic(instruction: str, kinds: tuple[str, ...], rng: np.random.Generator) -> str:
    """A rewrite of an instruction outside the template: frames and leading-verb synonyms."""
    core = instruction.strip()
    verb = next(
        (v for v in sorted(lx.GENERIC_VERBS, key=len, reverse=True) if core.startswith(v + " ")),
        None,
    )
    if "synonym" in kinds and verb is not None:
        new = _pick(rng, lx.GENERIC_VERBS[verb])
        core, verb = new + core[len(verb) :], new
    before = after = prefix = ""
    if "polite" in kinds:
        before, verb_form, after = lx.POLITE_FRAMES[int(rng.integers(len(lx.POLITE_FRAMES)))]
        if verb_form == "gerund":
            if verb in lx.GERUNDS:
                core = lx.GERUNDS[verb] + core[len(verb) :]
            else:  # no gerund known for this verb: fall back to the plainest request
                before, after = lx.POLITE_FRAMES[0][0], lx.POLITE_FRAMES[0][2]
    if "context" in kinds:
        if rng.random() < 0.6:
            prefix = _pick(rng, lx.CONTEXT_PREFIXES)
        else:
            core += _pick(rng, lx.CONTEXT_SUFFIXES)
    return prefix + before + core + after


def _kind_combinations(available: tuple[str, ...]) -> list[tuple[str, ...]]:
    return [
        combo
        for r in range(1, len(available) + 1)
        for combo in itertools.combinations(available, r)
    ]


@functools.lru_cache(maxsize=64)
def rewrite_pool(instruction: str) -> tuple[Rewrite, ...]:
    """Every candidate rewrite of ``instruction``, distinct, in a fixed order.

    Template instructions draw from all four kinds; others from ``"synonym"`` (their
    leading verb only), ``"context"`` and ``"polite"``.
    """
    if not isinstance(instruction, str) or not instruction.strip():
        raise ValueError(f"instruction must be a non-empty string, got {instruction!r}")
    meaning = interpret(instruction)
    available = KINDS if meaning is not None else ("synonym", "context", "polite")
    seen: dict[str, tuple[str, ...]] = {}
    for index, kinds in enumerate(_kind_combinations(available)):
        entropy = [_POOL_SALT, zlib.crc32(instruction.encode("utf-8")), index]
        rng = np.random.default_rng(np.random.SeedSequence(entropy))
        for _ in range(_DRAWS_PER_COMBINATION):
            if meaning is not None:
                text = _draw(meaning, kinds, rng)
            else:
                text = _draw_generic(instruction, kinds, rng)
            if text != instruction and text not in seen:
                seen[text] = kinds
    return tuple(Rewrite(t, k, departure(instruction, t)) for t, k in seen.items())
