"""The vocabulary of the language shift: surface forms for the LIBERO-Spatial tasks' words.

Every concept of the ten LIBERO-Spatial instructions (the objects, the spatial relations,
the two verbs) has a *canonical* form (LIBERO's own wording), *synonyms* (other words
for the same thing) and, for objects, *functional descriptions* (what the thing is or is
for). Around the whole request, *polite or indirect frames* and *added context* change
the wording without changing the task, as LIBERO-Plus's four kinds of language
perturbation do.

Choices that keep the meaning:

- No surface form is shared by two concepts, and no object's description names another
  object of the scene (the bowl is a "vessel" or "container", never a "dish"; the plate
  is the only "dish"; the ramekin is a "cup" or "pot"), so every rewrite still picks out
  one target and one goal.
- The source relation is never dropped: there are two identical black bowls, and only the
  relation says which one to pick up.
- Context never asks for anything more: it gives a reason or a moment, not an extra task.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Concept:
    """A thing the instructions name, with its alternative surface forms (no article)."""

    canonical: str
    synonyms: tuple[str, ...]
    functional: tuple[str, ...] = ()

    @property
    def forms(self) -> tuple[str, ...]:
        """Every surface form, canonical first."""
        return (self.canonical, *self.synonyms, *self.functional)


@dataclass(frozen=True)
class Verb:
    """A verb phrase as ``(base, gerund)`` pairs; the first pair is the canonical one."""

    forms: tuple[tuple[str, str], ...]


OBJECTS: dict[str, Concept] = {
    "black_bowl": Concept(
        "black bowl",
        (
            "dark bowl",
            "black-colored bowl",
            "dark-colored bowl",
            "jet-black bowl",
            "charcoal bowl",
            "ebony bowl",
            "black soup bowl",
        ),
        (
            "dark-hued vessel",
            "black vessel used for holding soup",
            "dark round container for serving soup",
            "deep black vessel you eat cereal from",
            "dark-colored serving vessel",
        ),
    ),
    "plate": Concept(
        "plate",
        ("serving plate", "dinner plate", "platter", "round plate", "flat plate"),
        (
            "flat dish used for serving food",
            "flat round dish you eat from",
            "shallow dish that food is served on",
            "flat serving dish",
        ),
    ),
    "ramekin": Concept(
        "ramekin",
        ("porcelain ramekin", "small ramekin", "ceramic ramekin", "little ramekin"),
        (
            "small oven-safe cup used for baking custards",
            "little porcelain pot used for souffles",
            "small white baking cup",
            "tiny ceramic cup for baking desserts",
        ),
    ),
    "cookie_box": Concept(
        "cookie box",
        ("box of cookies", "biscuit box", "cookie carton", "box of biscuits"),
        (
            "cardboard box that holds the cookies",
            "package the biscuits come in",
            "snack box full of cookies",
        ),
    ),
    "wooden_cabinet": Concept(
        "wooden cabinet",
        ("wood cabinet", "wooden cupboard", "timber cabinet", "cabinet made of wood"),
        (
            "wooden storage unit with drawers",
            "wooden piece of furniture used for storage",
            "wooden chest used to store things",
        ),
    ),
    "top_drawer": Concept(
        "top drawer",
        ("upper drawer", "topmost drawer", "uppermost drawer", "highest drawer"),
        ("upper sliding compartment", "top sliding storage compartment"),
    ),
    "stove": Concept(
        "stove",
        ("stovetop", "cooktop", "cooker", "hob"),
        (
            "cooking appliance",
            "flat appliance used for heating pans",
            "appliance you cook food on",
        ),
    ),
}
"""The objects of the scene the instructions name."""

TABLE_CENTER = Concept(
    "from table center",
    (
        "from the table center",
        "from the center of the table",
        "from the middle of the table",
        "from the centre of the table",
        "in the middle of the table",
        "at the center of the table",
        "at the table center",
        "from the table's center",
        "that sits in the middle of the table",
        "located at the center of the table",
        "which is in the center of the table",
    ),
    ("from the middle of the work surface", "from the centre of the tabletop"),
)
"""Task 2's source: a place, not an object, so the whole phrase is one concept."""

RELATIONS: dict[str, Concept] = {
    # Besides other prepositions, the paraphrases people write: "from" prepositions ("from
    # the top drawer of ...") and relative clauses ("the bowl that sits next to ...").
    "between": Concept(
        "between",
        (
            "in between",
            "in the space between",
            "midway between",
            "in the gap between",
            "from between",
            "that sits between",
            "located between",
            "which is between",
            "lying between",
            "found between",
        ),
    ),
    "next_to": Concept(
        "next to",
        (
            "beside",
            "adjacent to",
            "alongside",
            "right beside",
            "right next to",
            "close beside",
            "from next to",
            "from beside",
            "that sits next to",
            "located next to",
            "which is beside",
            "lying next to",
            "found beside",
            "by",
        ),
    ),
    "on": Concept(
        "on",
        (
            "on top of",
            "atop",
            "resting on",
            "sitting on",
            "that is on",
            "from on top of",
            "off",
            "off the top of",
            "that sits on",
            "located on",
            "which is on top of",
            "lying on",
            "found on",
        ),
    ),
    "in": Concept(
        "in",
        (
            "inside",
            "within",
            "sitting in",
            "that is inside",
            "from",
            "from inside",
            "out of",
            "that sits in",
            "located in",
            "which is in",
            "kept in",
            "stored in",
        ),
    ),
}
"""Where the target bowl is: the relations of the source phrase."""

GOAL_RELATION = Concept("on", ("onto", "on top of", "atop"))
"""Where the bowl goes: "place it *on* the plate"."""

PICK = Verb(
    (
        ("pick up", "picking up"),
        ("lift", "lifting"),
        ("grab", "grabbing"),
        ("take", "taking"),
        ("grasp", "grasping"),
        ("get", "getting"),
        ("collect", "collecting"),
        ("lift up", "lifting up"),
    )
)
PLACE = Verb(
    (
        ("place", "placing"),
        ("put", "putting"),
        ("set", "setting"),
        ("lay", "laying"),
        ("rest", "resting"),
        ("position", "positioning"),
        ("deposit", "depositing"),
    )
)
MOVE = Verb(
    (
        ("move", "moving"),
        ("transfer", "transferring"),
        ("carry", "carrying"),
        ("relocate", "relocating"),
        ("bring", "bringing"),
    )
)
"""One verb for the whole pick-and-place ("move the black bowl ... onto the plate")."""

MOVE_GOAL = ("onto", "over onto", "on to")
CONJUNCTIONS = (" and ", " and then ", ", then ", " and afterwards ")

POLITE_FRAMES: tuple[tuple[str, str, str], ...] = (
    # (text before the request, verb form, text after it)
    ("please ", "base", ""),
    ("", "base", ", please"),
    ("could you ", "base", "?"),
    ("can you ", "base", "?"),
    ("would you ", "base", "?"),
    ("could you please ", "base", "?"),
    ("would you mind ", "gerund", "?"),
    ("I'd like you to ", "base", ""),
    ("I need you to ", "base", ""),
    ("it would be great if you could ", "base", ""),
    ("do you think you could ", "base", "?"),
    ("kindly ", "base", ""),
    ("I would appreciate it if you would ", "base", ""),
    ("if you don't mind, ", "base", ""),
)
"""Polite or indirect requests around the task."""

CONTEXT_PREFIXES: tuple[str, ...] = (
    "after washing your hands, ",
    "we are about to have dinner, so ",
    "when you are ready, ",
    "the table needs tidying, so ",
    "to help me set the table, ",
    "as the next step of cleaning up, ",
    "before the guests arrive, ",
    "once your arm has come to rest, ",
    "I am preparing a meal; ",
    "it is almost lunchtime, so ",
)
CONTEXT_SUFFIXES: tuple[str, ...] = (
    " so that we can serve lunch",
    " before the guests arrive",
    " when you have a moment",
    " to get the table ready for dinner",
    " so the kitchen looks tidy",
)
"""Added context: a reason or a moment, before or after the request."""

GENERIC_VERBS: dict[str, tuple[str, ...]] = {
    "pick up": ("lift", "grab", "take"),
    "place": ("put", "set"),
    "put": ("place", "set"),
    "open": ("pull open",),
    "close": ("shut",),
    "push": ("press",),
    "turn on": ("switch on",),
    "turn off": ("switch off",),
    "lift": ("pick up", "raise"),
}
"""Verb synonyms for instructions outside the ten tasks (whole-word replacement)."""

GERUNDS: dict[str, str] = {
    base: gerund for verb in (PICK, PLACE, MOVE) for base, gerund in verb.forms
} | {
    "pull open": "pulling open",
    "open": "opening",
    "shut": "shutting",
    "close": "closing",
    "press": "pressing",
    "push": "pushing",
    "turn on": "turning on",
    "switch on": "switching on",
    "turn off": "turning off",
    "switch off": "switching off",
    "raise": "raising",
    "stack": "stacking",
}
"""Gerunds of the verbs an instruction may start with ("would you mind *lifting* ...")."""
