"""Instruction and answer templates for affordance queries (3D-ADLLM style).

An instruction names the object and the affordance, phrased with one of several dozen
templates; some templates also name the part (``"grasp the mug's handle"``). The
affordance is phrased with the closed-set vocabulary for training or with OpenAD's open-set
names for evaluation (``vocabulary="open"``).

No closed-set phrase is an OpenAD open-set name in any inflection (a test expands every
template over every category and affordance): ``pushable`` is "shove", ``pourable`` "tip the
contents out of" and ``wrap_grasp`` "clasp", so the open split asks in words no training
instruction used. The ``"natural"`` instruction style (:func:`training_instruction`, the
grammar of :mod:`voxafford_core.data.grammar`) phrases requests as people type them;
``"mixed"`` draws each instruction from one style or the other.
"""

from __future__ import annotations

import re

import numpy as np

from voxafford_core.data.affordances import AFFORDANCES, CATEGORY_AFFORDANCES, OPENAD_OPEN_NAMES
from voxafford_core.data.grammar import OBJECT_NAMES, make_natural_instruction

__all__ = [
    "ANSWER_TOKEN",
    "INSTRUCTION_STYLES",
    "TEMPLATES",
    "TEMPLATES_WITH_PART",
    "affordance_phrase",
    "as_instruction",
    "make_answer",
    "make_instruction",
    "names_an_object",
    "object_phrase",
    "training_instruction",
    "unname_object",
    "with_category",
]

INSTRUCTION_STYLES = ("templates", "natural", "mixed")
"""How training instructions are phrased: ``templates`` (:func:`make_instruction`),
``natural`` (:func:`voxafford_core.data.grammar.make_natural_instruction`) or ``mixed`` (each
instruction one or the other, even odds)."""

ANSWER_TOKEN = "[SEG]"
"""The placeholder the answer ends with; the model replaces it with its mask tokens."""

# Verb phrases that fit "can be used to {affordance}" and "where would you {affordance} it".
_CLOSED_PHRASES: dict[str, str] = {
    "grasp": "grasp", "contain": "contain things", "lift": "lift", "openable": "open",
    "layable": "lie on", "sittable": "sit on", "support": "support things",
    "wrap_grasp": "clasp", "pourable": "tip the contents out of", "move": "move",
    "displaY": "display", "pushable": "shove", "pull": "pull", "listen": "listen",
    "wear": "wear", "press": "press", "cut": "cut", "stab": "stab",
}  # fmt: skip
_OPEN_PHRASES: dict[str, str] = dict(zip(AFFORDANCES, OPENAD_OPEN_NAMES[:-1]))

_OBJECT_PHRASES = {"fruit": "fruit", "earphone": "headphones", "trashcan": "trash can",
                   "display": "monitor"}  # fmt: skip

TEMPLATES: tuple[str, ...] = (
    "where would you {affordance} this {object}?",
    "which part of the {object} can be used to {affordance}?",
    "show me where on the {object} to {affordance}.",
    "point out the region of the {object} used to {affordance}.",
    "segment the part of the {object} that lets you {affordance}.",
    "find the area of the {object} for the action '{affordance}'.",
    "highlight where on the {object} a person would {affordance}.",
    "i want to {affordance}. which region of the {object} should i use?",
    "what part of this {object} affords the action {affordance}?",
    "locate the {affordance} region on the {object}.",
    "if you had to {affordance}, where on the {object} would you act?",
    "mark the points of the {object} suited to {affordance}.",
    "on this {object}, where is the affordance '{affordance}'?",
    "which region of the {object} supports the action '{affordance}'?",
    "help me {affordance} with the {object}: where should i interact?",
    "identify the {object} region that can be used to {affordance}.",
    "give me the mask of the {object} for '{affordance}'.",
    "please segment where to {affordance} on the {object}.",
    "where should a robot interact with the {object} to {affordance}?",
    "the task is to {affordance}. which part of the {object} matters?",
    "detect the region of the {object} associated with '{affordance}'.",
    "to {affordance}, which area of the {object} would you use?",
    "can you find where the {object} can be used to {affordance}?",
    "predict the {affordance} affordance on the {object}.",
    "what region of the {object} is for the action {affordance}?",
    "where on the {object} does '{affordance}' apply?",
    "select the points of the {object} that afford '{affordance}'.",
    "tell me which part of the {object} is used to {affordance}.",
    "for the action '{affordance}', segment the relevant part of the {object}.",
    "where can i {affordance} using this {object}?",
    "show the affordance region of the {object} for {affordance}.",
    "which points on the {object} would you use to {affordance}?",
)

TEMPLATES_WITH_PART: tuple[str, ...] = (
    "{affordance} the {object}'s {part}.",
    "use the {part} of the {object} to {affordance}.",
    "the {object}'s {part} is where you {affordance}; segment it.",
    "find the {part} of the {object}, which you use to {affordance}.",
    "segment the {object}'s {part} for the action '{affordance}'.",
    "where is the {part} of the {object} that lets you {affordance}?",
    "highlight the {part} of the {object} used to {affordance}.",
    "i need to {affordance}: show me the {part} of the {object}.",
)


# Part templates read well only with a verb acting on the object ("grasp the mug's handle").
_PART_TEMPLATE_AFFORDANCES = frozenset(
    {"grasp", "lift", "openable", "move", "pushable", "pull", "press", "wear"}
)


def object_phrase(category: str) -> str:
    """How an instruction names a category (``"trashcan"`` -> ``"trash can"``)."""
    return _OBJECT_PHRASES.get(category, category)


def unname_object(text: str, category: str) -> str:
    """``text`` asking about "the object" in place of the ``category`` it names ("which part
    of the mug ..." -> "which part of the object ..."): a query that leaves the category to
    the geometry, as a robot hears "grasp it by the handle". Unchanged if the name is absent."""
    pattern = r"\b" + re.escape(object_phrase(category)) + r"\b"
    return re.sub(pattern, "object", text, count=1, flags=re.IGNORECASE)


# Every name an instruction may give a known category (the grammar's names include each
# object_phrase), longest first ("coffee mug" before "mug"), but a name that is also an
# affordance's verb ("display"): "where would you display" names nothing.
_ALL_OBJECT_NAMES = sorted(
    ({n for names in OBJECT_NAMES.values() for n in names} | set(OBJECT_NAMES))
    - set(_CLOSED_PHRASES.values()),
    key=len,
    reverse=True,
)
_OBJECT_NAME = re.compile(
    r"\b(?:" + "|".join(re.escape(n) for n in _ALL_OBJECT_NAMES) + r")(?:s|es)?\b", re.IGNORECASE
)
# "on the table" places the object on a tabletop robot's work surface; it names no object.
_LOCATION = re.compile(r"\b(?:on|from|off) the table\b", re.IGNORECASE)
# How the category hint names a category whose noun is plural.
_HINT_NOUNS = {"earphone": "a pair of headphones", "scissors": "a pair of scissors"}


def names_an_object(text: str) -> bool:
    """Whether ``text`` names an object of a known category (any of the grammar's names:
    "mug", "coffee mug", "skillet", "headphones"), a tabletop's "on the table" left aside:
    ``"grasp the mug"`` does, ``"grasp it by the handle"`` and ``"pick up the thing on the
    table"`` do not."""
    return bool(_OBJECT_NAME.search(_LOCATION.sub(" ", text)))


def with_category(text: str, category: str) -> str:
    """``text`` with the object's category stated after it, the form in which a request that
    names no object is told what the object is (:meth:`AffordancePredictor.query`):
    ``"grasp it by the handle"`` -> ``"grasp it by the handle (the object is a mug)."``."""
    category = " ".join(str(category).split())
    if not category:
        raise ValueError("with_category needs a category name")
    noun = _HINT_NOUNS.get(category)
    if noun is None:
        name = object_phrase(category).replace("_", " ")
        noun = f"{'an' if name[0].lower() in 'aeiou' else 'a'} {name}"
    body = " ".join(str(text).split()).rstrip(".?! ")
    return f"{body} (the object is {noun})."


def told_instruction(text: str, category: str | None) -> str:
    """The instruction the model reads for a request ``text``: told ``category``
    (:func:`with_category`) when one is given, and in the form every query takes
    (:func:`as_instruction`). The predictor and the training instructions both read a request
    through it, so that what the model is trained on and what it is asked agree."""
    return as_instruction(with_category(text, category) if category else text)


def affordance_phrase(affordance: str, vocabulary: str = "closed") -> str:
    """The verb phrase for ``affordance`` in the ``"closed"`` or ``"open"`` vocabulary."""
    table = {"closed": _CLOSED_PHRASES, "open": _OPEN_PHRASES}.get(vocabulary)
    if table is None:
        raise ValueError(f"vocabulary must be 'closed' or 'open', got {vocabulary!r}")
    if affordance not in table:
        raise ValueError(f"unknown affordance {affordance!r}; known: {list(AFFORDANCES)}")
    return table[affordance]


def _part_phrase(category: str, affordance: str) -> str | None:
    parts = CATEGORY_AFFORDANCES.get(category, {}).get(affordance)
    if not parts:
        return None
    names = [p.replace("_", " ") for p in parts]
    return names[0] if len(names) == 1 else " and ".join(names)


def make_instruction(
    category: str,
    affordance: str,
    rng: np.random.Generator,
    *,
    vocabulary: str = "closed",
    allow_part: bool = True,
) -> str:
    """A random instruction asking for ``affordance`` on a ``category`` object.

    With ``allow_part`` a quarter of the instructions also name the part; open-set
    instructions never do (the part name would give the answer away).
    """
    phrase = affordance_phrase(affordance, vocabulary)
    part = None
    if allow_part and vocabulary == "closed" and affordance in _PART_TEMPLATE_AFFORDANCES:
        part = _part_phrase(category, affordance)
    if part is not None and rng.random() < 0.25:
        template = TEMPLATES_WITH_PART[int(rng.integers(len(TEMPLATES_WITH_PART)))]
    else:
        template = TEMPLATES[int(rng.integers(len(TEMPLATES)))]
    text = template.format(affordance=phrase, object=object_phrase(category), part=part)
    return text[0].upper() + text[1:]


def training_instruction(
    category: str, affordance: str, rng: np.random.Generator, style: str = "templates"
) -> str:
    """A training instruction for ``affordance`` on a ``category`` object in ``style``
    (:data:`INSTRUCTION_STYLES`), drawn with ``rng``."""
    if style == "mixed":
        style = "templates" if rng.random() < 0.5 else "natural"
    if style == "templates":
        return make_instruction(category, affordance, rng)
    if style == "natural":
        return make_natural_instruction(category, affordance, rng)
    raise ValueError(f"instruction style must be one of {INSTRUCTION_STYLES}, got {style!r}")


def as_instruction(text: str) -> str:
    """``text`` in the form every training instruction has: whitespace runs made single spaces,
    the first letter upper-case, and a full stop added unless it ends in ``.``, ``?`` or ``!``.

    The LLM reads ``"grasp the pan by its handle"`` and ``"Grasp the pan by its handle."`` as
    different token sequences, and only the second kind was ever trained on; queries from
    people and other nodes are put in that form before the model sees them.
    """
    words = " ".join(str(text).split())
    if not words:
        return words
    words = words[0].upper() + words[1:]
    return words if words[-1] in ".?!" else words + "."


def make_answer(category: str, affordance: str) -> str:
    """The target answer text, ending in :data:`ANSWER_TOKEN`."""
    part = _part_phrase(category, affordance)
    where = f"the {part} of the {object_phrase(category)}" if part else "this region"
    return f"Sure, it is {where} {ANSWER_TOKEN}."
