"""The scripted agent's reading of the instruction: which bowl to pick up.

LIBERO-Spatial's ten instructions all read "pick up the black bowl <where> and place it on
the plate"; only ``<where>`` tells the two identical bowls apart. :func:`parse_instruction`
knows LIBERO's words and nothing else, as a policy fine-tuned on LIBERO's ten sentences
does: the relations "between", "next to", "on", "in" and "from table center", and the
nouns plate, ramekin, cookie box, stove, wooden cabinet, top drawer. It tolerates words
in between (an adjective, an article), not other words for the same thing.

A rewritten instruction therefore reads one of three ways (``Instruction.confidence``):

- ``1.0``, parsed: a known relation and its objects (a polite frame or a synonym of the
  verb or of "black bowl" changes nothing);
- ``0.5``, partial: a known object near the bowl but no known relation ("beside the
  ramekin"); the agent takes the bowl nearest that object;
- ``0.0``, not understood: the agent guesses one of the bowls it sees.

The source phrase is what lies between "bowl" and LIBERO's "place"; when a rewrite uses
another verb the goal clause stays in it, and a known object there ("... onto the plate")
can mislead the partial reading, as a VLA is misled by a familiar word out of place.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

__all__ = ["Instruction", "parse_instruction", "RELATIONS"]

RELATIONS = ("between", "next_to", "on", "in", "table_center", "near")
"""What a parsed instruction can say about the target bowl (``"near"``: partial reading)."""

_NOUNS = {
    "plate": r"plate",
    "ramekin": r"ramekin",
    "cookie_box": r"cookie box",
    "flat_stove": r"stove",
    "wooden_cabinet": r"(?:wooden )?cabinet",
}
_GAP = r"(?:\s+[a-z-]+){0,2}?\s+"  # up to two words between a relation and its object (an
# article, an adjective): "next to the small ramekin"


def _noun(name: str) -> str:
    return rf"(?P<{name}>{_NOUNS[name]})\b"


_PATTERNS: tuple[tuple[str, tuple[str, ...], re.Pattern], ...] = tuple(
    (relation, refs, re.compile(pattern))
    for relation, refs, pattern in (
        (
            "between",
            ("plate", "ramekin"),
            rf"\bbetween{_GAP}(?:plate{_GAP[:-4]}\s+and{_GAP}ramekin|ramekin{_GAP[:-4]}\s+and"
            rf"{_GAP}plate)\b",
        ),
        ("in", ("drawer", "wooden_cabinet"), rf"\bin{_GAP}top drawer\b"),
        ("table_center", (), r"\btable cent(?:er|re)\b"),
        *(
            ("next_to", (name,), rf"\bnext to{_GAP}{_noun(name)}")
            for name in ("cookie_box", "ramekin", "plate")
        ),
        *(
            ("on", (name,), rf"\bon{_GAP}{_noun(name)}")
            for name in ("cookie_box", "ramekin", "flat_stove", "wooden_cabinet")
        ),
    )
)


@dataclass(frozen=True)
class Instruction:
    """What the agent understood.

    Attributes:
        text: the instruction as given.
        relation: one of :data:`RELATIONS`, or None when nothing was understood.
        refs: the objects the relation refers to (scene object names, plus ``"drawer"``).
        confidence: 1.0 parsed, 0.5 partial, 0.0 not understood.
    """

    text: str
    relation: str | None
    refs: tuple[str, ...]
    confidence: float


def _source_phrase(text: str) -> str:
    """The words after "bowl" and before LIBERO's "place" (the whole rest without it)."""
    bowl = re.search(r"\bbowl\b", text)
    rest = text[bowl.end() :] if bowl else text
    place = re.search(r"\bplace\b", rest)
    if place:
        rest = re.sub(r"\s*\band\s*$", "", rest[: place.start()])
    return " " + rest.strip() + " "


def parse_instruction(text: str) -> Instruction:
    """Read which bowl an instruction asks for.

    Example:
        >>> read = parse_instruction(
        ...     "pick up the black bowl next to the ramekin and place it on the plate")
        >>> read.relation, read.refs, read.confidence
        ('next_to', ('ramekin',), 1.0)
        >>> read = parse_instruction("grab the dark bowl beside the ramekin, then set it down")
        >>> read.relation, read.refs, read.confidence
        ('near', ('ramekin',), 0.5)
    """
    if not isinstance(text, str):
        raise TypeError(f"the instruction must be a str; got {type(text).__name__}")
    norm = " ".join(re.findall(r"[a-z]+(?:-[a-z]+)*", text.lower()))
    source = _source_phrase(norm)
    for relation, refs, pattern in _PATTERNS:
        if pattern.search(source):
            return Instruction(text, relation, refs, 1.0)
    # Partial reading: the first known object named in the source phrase.
    found = [
        (m.start(), name)
        for name, noun in _NOUNS.items()
        for m in [re.search(rf"\b{noun}\b", source)]
        if m
    ]
    if found:
        return Instruction(text, "near", (min(found)[1],), 0.5)
    return Instruction(text, None, (), 0.0)
