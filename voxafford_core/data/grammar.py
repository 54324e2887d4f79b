"""Training instructions as people write them: a grammar of requests for affordance regions.

An instruction is ``prefix + core + suffix`` with surface noise on top:

- the *core* is a sentence frame of one mood (an imperative command, a question or an indirect
  request, "i need to ...") around a verb phrase of the affordance, whose object is named
  ("the red coffee mug", "this skillet") or not ("it", "this thing", "the thing on the
  table"), and which names the part that carries the affordance or not ("by its handle"); or
  a stated need ("the tea mug needs emptying");
- the *prefix* and *suffix* add politeness and filler words ("could you", "hey robot,",
  "please", "thanks");
- the surface noise is casing, end punctuation and typos.

Every affordance has many verb phrases, and none of them uses one of OpenAD's open-set names
(:data:`~voxafford_core.data.affordances.OPENAD_OPEN_NAMES`, in any inflection: "pushing",
"pours", "pourable"), so that open-set evaluation asks with words the model never read. The
phrase inventory is finite: :func:`inventory` gives it as products of slots (:class:`Template`),
about 250 million sentences before surface noise, and :func:`find_in_inventory` finds exactly
whether any of them contains a phrase, without listing them. The tests scan it for open-set
names and for the natural-language held-out phrasings (``voxafford_core/data/heldout/``): no
training instruction contains one. A bare "the mug" never follows a verb, because short
held-out phrasings such as "lift the mug" would otherwise be inside training sentences; the
grammar says "this mug", "the red mug", "it" instead.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Iterator
from dataclasses import dataclass

import numpy as np

from voxafford_core.data.affordances import AFFORDANCES, CATEGORY_AFFORDANCES, OPENAD_OPEN_NAMES

__all__ = [
    "MOODS",
    "OBJECT_NAMES",
    "Template",
    "contains_open_name",
    "find_in_inventory",
    "inventory",
    "make_natural_instruction",
    "normalize",
    "open_name_pattern",
    "templates",
]

MOODS = ("imperative", "question", "indirect")

# ---------------------------------------------------------------------------------------------
# Objects and parts.

OBJECT_NAMES: dict[str, tuple[str, ...]] = {
    "mug": ("mug", "coffee mug", "tea mug"),
    "cup": ("cup", "tumbler", "drinking cup"),
    "bowl": ("bowl", "soup bowl", "mixing bowl"),
    "bottle": ("bottle", "water bottle", "flask"),
    "knife": ("knife", "kitchen knife", "chef's knife"),
    "scissors": ("scissors", "pair of scissors", "shears"),
    "pan": ("pan", "frying pan", "skillet"),
    "ladle": ("ladle", "soup ladle", "serving ladle"),
    "fruit": ("fruit", "piece of fruit", "orange"),
    "vase": ("vase", "flower vase", "ceramic vase"),
    "bag": ("bag", "tote bag", "handbag"),
    "laptop": ("laptop", "notebook computer", "laptop computer"),
    "door": ("door", "wooden door", "room door"),
    "faucet": ("faucet", "kitchen tap", "sink faucet"),
    "chair": ("chair", "dining chair", "wooden chair"),
    "table": ("table", "kitchen table", "dining table"),
    "hat": ("hat", "sun hat", "straw hat"),
    "earphone": ("headphones", "headset", "pair of headphones"),
    "keyboard": ("keyboard", "computer keyboard", "keypad"),
    "display": ("monitor", "computer monitor", "display"),
    "trashcan": ("trash can", "garbage can", "wastebasket"),
    "bed": ("bed", "single bed", "double bed"),
}
"""How the grammar names each category."""

# Named objects: {n} is one of OBJECT_NAMES. A bare "the {n}" after the verb is left to the
# held-out phrasings ("lift the mug"), so that no training instruction contains one.
_NAMED_FORMS = (
    "this {n}",
    "that {n}",
    "our {n}",
    "your {n}",
    "the red {n}",
    "the white {n}",
    "the small {n}",
    "the big {n}",
    "the old {n}",
)
# Objects left unnamed, so that the category must come from the geometry.
_UNNAMED_FORMS = (
    "it",
    "this",
    "that",
    "this thing",
    "that thing",
    "the thing on the table",
    "the object",
    "this object",
    "the item in front of you",
)
_PRONOUNS = frozenset({"it", "this", "that"})

# What a part is called in speech (the mesh parts of voxafford_core.data.shapes).
_PART_WORDS: dict[str, tuple[str, ...]] = {
    "handle": ("handle",),
    "inner": ("inside", "interior"),
    "rim": ("rim", "lip"),
    "body": ("body", "outside"),
    "bottom": ("bottom", "underside"),
    "neck": ("neck",),
    "shoulder": ("shoulder",),
    "cap": ("cap", "lid"),
    "edge": ("edge", "cutting edge"),
    "tip": ("tip", "pointed end"),
    "blade": ("blades", "cutting blades"),
    "opening": ("opening", "mouth"),
    "screen": ("screen",),
    "keyboard": ("keyboard", "keys"),
    "lid": ("lid", "top half"),
    "base": ("base", "lower half"),
    "panel": ("panel", "flat surface"),
    "leg": ("legs",),
    "top": ("top", "surface"),
    "brim": ("brim",),
    "headband": ("headband", "band"),
    "cushion": ("ear cushions", "ear cups"),
    "key": ("keys", "buttons"),
    "mattress": ("mattress",),
    "mattress_side": ("side of the mattress", "mattress edge"),
    "frame": ("frame",),
    "back": ("back",),
    "seat": ("seat",),
}
# The "edge" of a table is a part too (move it by the edge).
_CATEGORY_PART_WORDS: dict[tuple[str, str], tuple[str, ...]] = {
    ("table", "edge"): ("edge", "side"),
    ("door", "handle"): ("handle", "knob"),
    ("faucet", "handle"): ("handle", "lever"),
    ("bag", "handle"): ("handles", "straps"),
    ("scissors", "handle"): ("handles", "finger loops"),
}

# ---------------------------------------------------------------------------------------------
# Verb phrases per affordance: {o} is the object, {p} the part. "without part" phrases first,
# then phrases naming the part.

_VERBS: dict[str, tuple[str, ...]] = {
    "grasp": (
        "pick up {o}", "pick {o} up", "take hold of {o}", "get a grip on {o}", "grip {o}",
        "get hold of {o}", "clutch {o}", "seize {o}", "grasp {o}", "hold onto {o}",
        "fetch {o}", "bring me {o}", "pass {o} to me", "hand {o} over",
    ),
    "contain": (
        "put something in {o}", "put things into {o}", "fill {o}", "fill {o} up",
        "store stuff in {o}", "keep things in {o}", "place items inside {o}", "load {o}",
        "stash things in {o}", "drop something into {o}", "put water in {o}",
        "pack things into {o}",
    ),
    "lift": (
        "lift {o}", "hoist {o}", "hoist {o} up", "elevate {o}",
        "heave {o} up", "get {o} up off the surface", "bring {o} up high", "lift up {o}",
    ),
    "openable": (
        "open {o}", "open up {o}", "open {o} up", "get {o} open", "flip {o} open",
        "crack {o} open", "twist {o} open", "get into {o}",
    ),
    "layable": (
        "lie on {o}", "lie down on {o}", "lay down on {o}", "stretch out on {o}",
        "sleep on {o}", "nap on {o}", "recline on {o}", "lie flat on {o}",
    ),
    "sittable": (
        "sit on {o}", "perch on {o}", "settle onto {o}",
        "plop down on {o}", "sit yourself down on {o}", "be seated on {o}",
    ),
    "support": (
        "put something on {o}", "set things down on {o}", "place objects on {o}",
        "stand things on {o}", "lean against {o}", "stack things on {o}",
        "balance something on {o}", "put weight on {o}", "set {o} down flat",
    ),
    "wrap_grasp": (
        "get your whole hand around {o}", "close your hand around {o}", "cup {o} in one hand",
        "hug {o}", "encircle {o} with your fingers", "hold {o} around the outside",
        "put your fingers all the way around {o}", "fold your hand around {o}",
        "hold {o} in a full-hand grip", "clasp {o} all around",
    ),
    "pourable": (
        "empty out {o}", "tip out {o}", "tip {o} out", "tilt {o} to get the liquid out",
        "decant from {o}", "drain {o}", "tip the contents out of {o}",
        "spill the contents of {o}", "dump out {o}", "get the liquid out of {o}",
        "serve liquid from {o}", "let the water flow out of {o}",
    ),
    "move": (
        "move {o}", "shift {o}", "slide {o} over", "relocate {o}", "carry {o} elsewhere",
        "bring {o} closer", "take {o} somewhere else", "transfer {o} to the shelf",
        "scoot {o} over", "get {o} out of the way", "set {o} in a new spot",
    ),
    "displaY": (
        "watch something on {o}", "view images on {o}", "see what {o} shows",
        "read the text on {o}", "look at the picture on {o}", "check what is on {o}",
        "display something on {o}", "watch a video on {o}",
    ),
    "pushable": (
        "shove {o}", "shove {o} shut", "give {o} a shove", "nudge {o}", "nudge {o} closed",
        "lean into {o}", "bump {o} open with your hip", "shoulder {o} open",
        "swing {o} away from you",
    ),
    "pull": (
        "pull {o}", "pull on {o}", "pull {o} toward you", "tug {o}", "tug on {o}",
        "yank {o}", "yank {o} open", "draw {o} toward you", "pull {o} closed behind you",
    ),
    "listen": (
        "listen to songs with {o}", "listen through {o}", "play audio through {o}",
        "use {o} to listen", "get sound from {o}", "listen to a podcast on {o}",
        "tune in with {o}",
    ),
    "wear": (
        "wear {o}", "put {o} on", "try {o} on", "don {o}", "slip {o} on", "put on {o}",
        "have {o} on",
    ),
    "press": (
        "press {o}", "type on {o}", "hit a key on {o}", "tap the keys on {o}",
        "press a button on {o}", "key in a password on {o}", "tap on {o}",
        "strike a key on {o}", "punch in numbers on {o}",
    ),
    "cut": (
        "cut with {o}", "cut something with {o}", "chop with {o}", "carve with {o}",
        "trim something with {o}", "snip with {o}", "dice vegetables with {o}",
        "saw through bread with {o}", "cut some paper with {o}",
    ),
    "stab": (
        "stab with {o}", "poke with {o}", "pierce something with {o}", "puncture with {o}",
        "prick something with {o}", "skewer with {o}", "spear food with {o}",
        "stick {o} into something",
    ),
}  # fmt: skip

# Phrases that suit one category only ("turn on the faucet", not "turn on the bottle").
_CATEGORY_VERBS: dict[tuple[str, str], tuple[str, ...]] = {
    ("faucet", "openable"): ("turn on {o}", "turn {o} on", "get water running from {o}"),
    ("bottle", "openable"): ("unscrew {o}", "twist the cap off {o}"),
    ("bag", "openable"): ("unzip {o}", "undo the zip of {o}"),
    ("laptop", "openable"): ("flip up the lid of {o}", "fold {o} open"),
    ("door", "openable"): ("swing {o} open", "let me through {o}"),
    ("chair", "support"): ("put your back against {o}", "sit back against {o}"),
    ("bed", "support"): ("put weight on the frame of {o}",),
}  # fmt: skip

_PART_VERBS: dict[str, tuple[str, ...]] = {
    "grasp": (
        "pick up {o} by {p}", "hold {o} by {p}", "grip {o} at {p}", "take {o} by {p}",
        "grasp {o} by {p}", "take hold of {o} at {p}",
    ),
    "contain": ("put something in {p} of {o}", "fill {p} of {o}", "place items in {p}"),
    "lift": ("lift {o} by {p}", "hoist {o} up by {p}", "lift {o} using {p}"),
    "openable": ("open {o} at {p}", "open {o} using {p}", "twist {p} of {o}"),
    "layable": ("lie on {p} of {o}", "stretch out on {p}"),
    "sittable": ("sit on {p} of {o}", "perch on {p}"),
    "support": ("put something on {p} of {o}", "set things on {p}", "lean against {p}"),
    "wrap_grasp": ("close your hand around {p} of {o}", "hold {o} around {p}"),
    "pourable": ("tip {o} out over {p}", "empty {o} over {p}"),
    "move": ("move {o} by {p}", "shift {o} by {p}", "slide {o} over by {p}"),
    "displaY": ("look at {p} of {o}", "watch {p} of {o}"),
    "pushable": ("shove {o} at {p}", "shove against {p} of {o}"),
    "pull": ("pull {o} by {p}", "tug on {p} of {o}", "pull on {p}"),
    "listen": ("put {p} of {o} over your ears", "listen through {p}"),
    "wear": ("put {p} of {o} on your head", "fit {p} of {o} over your head"),
    "press": ("hit {p} of {o}", "tap {p}", "strike {p}"),
    "cut": ("cut with {p} of {o}", "use {p} of {o} to cut", "chop with {p}"),
    "stab": ("stab with {p} of {o}", "poke something with {p}", "pierce it with {p}"),
}  # fmt: skip

# Whole indirect sentences: a need, without the verb of a command.
_GOALS: dict[str, tuple[str, ...]] = {
    "grasp": ("{o} needs picking up", "i would like {o} in my hand"),
    "contain": ("something needs to go inside {o}", "there is stuff to put away in {o}"),
    "lift": ("{o} has to come up off the surface", "{o} needs lifting"),
    "openable": ("{o} is still closed", "{o} has to be opened"),
    "layable": ("i'm sleepy and {o} looks comfy", "i would like to lie on {o}"),
    "sittable": ("i'd like somewhere to sit, maybe {o}", "my feet hurt, {o} looks good to sit on"),
    "support": ("i need a surface like {o} to put stuff on", "something has to stand on {o}"),
    "wrap_grasp": ("{o} needs a full-hand hold", "{o} should be held all around"),
    "pourable": ("the liquid in {o} has to come out", "{o} needs emptying"),
    "move": ("{o} is in the wrong place", "{o} needs to go somewhere else"),
    "displaY": ("i'd like to see what's on {o}", "there's something to look at on {o}"),
    "pushable": ("{o} needs a shove to close", "{o} only opens away from me"),
    "pull": ("{o} opens toward me", "{o} needs a tug"),
    "listen": ("i'd like some music from {o}", "the audio should come through {o}"),
    "wear": ("{o} should go on my head", "i'd like to have {o} on"),
    "press": ("a key on {o} needs hitting", "something has to be typed on {o}"),
    "cut": ("the bread needs cutting with {o}", "something has to be cut using {o}"),
    "stab": ("something needs poking with {o}", "i'd like to pierce something with {o}"),
}  # fmt: skip

# ---------------------------------------------------------------------------------------------
# Sentence frames per mood around a verb phrase {vp} (base form) or its gerund {ger}.

_FRAMES: dict[str, tuple[str, ...]] = {
    "imperative": (
        "{vp}",
        "show me how you would {vp}",
        "point to where you would {vp}",
        "mark the spot to {vp}",
        "highlight the part used to {vp}",
        "find the place to {vp}",
        "tell me where to {vp}",
        "get ready to {vp}",
        "help me {vp}",
        "segment the region for {ger}",
        "mark the area for {ger}",
        "locate the part you need to {vp}",
        "figure out how to {vp}",
    ),
    "question": (
        "where should i {vp}",
        "where would you {vp}",
        "how would you {vp}",
        "how can i {vp}",
        "which part would you use to {vp}",
        "what part is for {ger}",
        "what area lets me {vp}",
        "which region is good for {ger}",
        "is there a good spot to {vp}",
        "could you tell me where to {vp}",
        "do you know how to {vp}",
        "what's the best way to {vp}",
        "which bit is used for {ger}",
        "any idea how to {vp}",
    ),
    "indirect": (
        "i need to {vp}",
        "i want to {vp}",
        "i'd like to {vp}",
        "i'm trying to {vp}",
        "i am about to {vp}",
        "i have to {vp}",
        "my plan is to {vp}",
        "we should {vp}",
        "it would help to {vp}",
        "someone has to {vp}",
        "the next step is to {vp}",
        "let's {vp}",
        "time to {vp}",
        "i'm going to {vp}",
    ),
}

_PREFIXES: dict[str, tuple[str, ...]] = {
    "imperative": (
        "", "please", "can you", "could you", "would you", "will you", "robot,", "hey robot,",
        "hey,", "ok,", "ok so", "alright,", "go ahead and", "now", "kindly", "um", "uh",
        "quickly", "carefully", "i'd like you to", "i need you to", "i want you to",
    ),
    "question": (
        "", "hey,", "um", "so", "quick question,", "robot,", "ok so", "sorry,", "excuse me,",
    ),
    "indirect": ("", "hey,", "so", "um", "ok", "well", "robot,", "look,", "hmm"),
}  # fmt: skip
_SUFFIXES: dict[str, tuple[str, ...]] = {
    "imperative": (
        "", "please", "for me", "thanks", "thank you", "now", "carefully", "if you can",
        "when you get a chance", "right now", "quickly", "ok", "thx", "pls",
    ),
    "question": ("", "please", "exactly", "do you know", "any idea", "robot"),
    "indirect": ("", "can you help", "any help", "help me out", "please help", "what should i use"),
}  # fmt: skip

# Gerunds of the verbs that open a verb phrase (spelled out: English doubles some consonants).
_GERUNDS: dict[str, str] = {
    "pick": "picking", "take": "taking", "get": "getting", "grip": "gripping",
    "clutch": "clutching", "seize": "seizing", "grasp": "grasping", "hold": "holding",
    "fetch": "fetching", "bring": "bringing", "pass": "passing", "hand": "handing",
    "put": "putting", "fill": "filling", "store": "storing", "keep": "keeping",
    "place": "placing", "load": "loading", "stash": "stashing", "drop": "dropping",
    "pack": "packing", "lift": "lifting", "hoist": "hoisting", "elevate": "elevating",
    "heave": "heaving", "open": "opening", "flip": "flipping", "crack": "cracking",
    "twist": "twisting", "swing": "swinging", "turn": "turning", "lie": "lying",
    "lay": "laying", "stretch": "stretching", "sleep": "sleeping", "nap": "napping",
    "recline": "reclining", "sit": "sitting", "perch": "perching", "settle": "settling",
    "plop": "plopping", "be": "being", "set": "setting", "stand": "standing",
    "lean": "leaning", "stack": "stacking", "balance": "balancing", "cup": "cupping",
    "hug": "hugging", "encircle": "encircling", "close": "closing", "fold": "folding",
    "clasp": "clasping", "empty": "emptying", "tip": "tipping", "tilt": "tilting",
    "decant": "decanting", "drain": "draining", "spill": "spilling", "dump": "dumping",
    "serve": "serving", "let": "letting", "move": "moving", "shift": "shifting",
    "slide": "sliding", "relocate": "relocating", "carry": "carrying",
    "transfer": "transferring", "scoot": "scooting", "watch": "watching", "view": "viewing",
    "see": "seeing", "read": "reading", "look": "looking", "check": "checking",
    "display": "displaying", "shove": "shoving", "give": "giving", "nudge": "nudging",
    "bump": "bumping", "shoulder": "shouldering", "pull": "pulling", "tug": "tugging",
    "yank": "yanking", "draw": "drawing", "listen": "listening", "play": "playing",
    "use": "using", "tune": "tuning", "wear": "wearing", "try": "trying", "don": "donning",
    "slip": "slipping", "have": "having", "press": "pressing", "type": "typing",
    "hit": "hitting", "tap": "tapping", "key": "keying", "strike": "striking",
    "punch": "punching", "cut": "cutting", "chop": "chopping", "carve": "carving",
    "trim": "trimming", "snip": "snipping", "dice": "dicing", "saw": "sawing",
    "stab": "stabbing", "poke": "poking", "pierce": "piercing", "puncture": "puncturing",
    "prick": "pricking", "skewer": "skewering", "spear": "spearing", "stick": "sticking",
    "fit": "fitting", "run": "running", "undo": "undoing", "unzip": "unzipping",
    "unscrew": "unscrewing",
}  # fmt: skip

# A particle right before the object reads wrong with a pronoun ("pick up it").
_PARTICLE_BEFORE_OBJECT = re.compile(r"\b(pick|lift|empty|tip|dump|put|open) (up|out|on) \{o\}")


def _gerund(vp: str) -> str:
    head, _, rest = vp.partition(" ")
    if head not in _GERUNDS:
        raise KeyError(f"no gerund for {head!r} (verb phrase {vp!r}); add it to _GERUNDS")
    return f"{_GERUNDS[head]} {rest}".strip()


def _part_words(category: str, affordance: str) -> tuple[str, ...]:
    words: list[str] = []
    for part in CATEGORY_AFFORDANCES.get(category, {}).get(affordance, ()):
        words += _CATEGORY_PART_WORDS.get((category, part), _PART_WORDS.get(part, ()))
    return tuple(dict.fromkeys(words))


def _object_phrases(category: str, named: bool) -> tuple[str, ...]:
    if not named:
        return _UNNAMED_FORMS
    return tuple(f.format(n=n) for f in _NAMED_FORMS for n in OBJECT_NAMES[category])


def _fill(vp: str, obj: str, part: str | None) -> str | None:
    """``vp`` with its slots filled, or None where the combination reads wrong."""
    if obj in _PRONOUNS and _PARTICLE_BEFORE_OBJECT.search(vp):
        return None
    if part is None and "{p}" in vp:
        return None
    text = vp.replace("{o}", obj)
    if part is not None:
        # "the handle of it" reads wrong: an unnamed object's part is "its handle".
        if "{p} of {o}" in vp and obj in _UNNAMED_FORMS:
            text = vp.replace("{p} of {o}", f"its {part}").replace("{o}", obj)
        text = text.replace("{p}", f"the {part}")
    return text


def _verb_phrases(category: str, affordance: str, obj: str, with_part: bool) -> Iterator[str]:
    if with_part:
        for part in _part_words(category, affordance):
            for vp in _PART_VERBS[affordance]:
                text = _fill(vp, obj, part)
                if text is None:
                    continue
                if " by the " in text:
                    # An unnamed object is held "by its handle"; a named one either way.
                    yield text.replace(" by the ", " by its ", 1)
                    if obj in _UNNAMED_FORMS:
                        continue
                yield text
    else:
        for vp in _VERBS[affordance] + _CATEGORY_VERBS.get((category, affordance), ()):
            text = _fill(vp, obj, None)
            if text is not None:
                yield text


def _check_affordance(category: str, affordance: str) -> None:
    if affordance not in AFFORDANCES:
        raise ValueError(f"unknown affordance {affordance!r}; known: {list(AFFORDANCES)}")
    if category not in OBJECT_NAMES:
        raise ValueError(f"unknown category {category!r}; known: {sorted(OBJECT_NAMES)}")


def _all_verb_phrases(category: str, affordance: str) -> tuple[str, ...]:
    out: dict[str, None] = {}
    for named in (True, False):
        for obj in _object_phrases(category, named):
            for with_part in (False, True):
                out.update(dict.fromkeys(_verb_phrases(category, affordance, obj, with_part)))
    return tuple(out)


@dataclass(frozen=True)
class Template:
    """A product of slots: every sentence joins one string of each slot with spaces (an empty
    string leaves its slot out). ``mood`` is the sentence's mood."""

    mood: str
    slots: tuple[tuple[str, ...], ...]

    def __len__(self) -> int:
        return int(np.prod([len(s) for s in self.slots]))

    def sentences(self) -> Iterator[str]:
        """Every sentence of the template (``len(self)`` of them)."""
        import itertools

        for combo in itertools.product(*self.slots):
            yield " ".join(w for w in combo if w)


def templates(category: str, affordance: str) -> list[Template]:
    """The grammar for ``affordance`` on a ``category`` object, before surface noise, as
    products of slots: prefix, frame start, verb phrase (object and part filled in), frame
    end, suffix; and prefix, need sentence, suffix."""
    _check_affordance(category, affordance)
    vps = _all_verb_phrases(category, affordance)
    gerunds = tuple(dict.fromkeys(_gerund(v) for v in vps))
    out = []
    for mood in MOODS:
        for frame in _FRAMES[mood]:
            slot = "{ger}" if "{ger}" in frame else "{vp}"
            pre, _, post = frame.partition(slot)
            phrases = gerunds if slot == "{ger}" else vps
            out.append(
                Template(
                    mood,
                    (_PREFIXES[mood], (pre.strip(),), phrases, (post.strip(),), _SUFFIXES[mood]),
                )
            )
    objects = _object_phrases(category, True) + _object_phrases(category, False)
    goals = tuple(dict.fromkeys(g.format(o=o) for g in _GOALS[affordance] for o in objects))
    out.append(Template("indirect", (_PREFIXES["indirect"], goals, _SUFFIXES["indirect"])))
    return out


def inventory(categories: tuple[str, ...] | None = None) -> dict[tuple[str, str], list[Template]]:
    """The whole phrase inventory: :func:`templates` of every (category, affordance) of
    ``categories`` (default: all) in
    :data:`~voxafford_core.data.affordances.CATEGORY_AFFORDANCES`."""
    cats = tuple(categories or CATEGORY_AFFORDANCES)
    return {(c, a): templates(c, a) for c in cats for a in CATEGORY_AFFORDANCES[c]}


def normalize(text: str) -> str:
    """``text`` lower-cased, punctuation but apostrophes made spaces, spaces single: the form
    in which a held-out phrasing is looked for in a training instruction."""
    text = re.sub(r"[^a-z0-9' ]+", " ", text.lower())
    return " ".join(text.split())


class _Slot:
    """A slot's normalised strings as word tuples, with their word prefixes and suffixes."""

    def __init__(self, strings: tuple[str, ...]):
        words = [tuple(normalize(s).split()) for s in strings]
        self.optional = any(not w for w in words)
        self.full = {w for w in words if w}
        self.prefixes = {w[:i] for w in self.full for i in range(1, len(w) + 1)}
        self.suffixes = {w[i:] for w in self.full for i in range(len(w))}
        self.vocabulary = {x for w in self.full for x in w}
        self.grams = {
            w[i:j] for w in self.full for i in range(len(w)) for j in range(i + 1, len(w) + 1)
        }


def _occurs(phrase: tuple[str, ...], slots: list[_Slot]) -> bool:
    """Whether some sentence of the slot product contains ``phrase`` as whole words."""
    k = len(phrase)
    if any(phrase in slot.grams for slot in slots):
        return True
    for i, slot in enumerate(slots):
        # The phrase starts inside an element of slot i (with its first j words) ...
        positions = {j for j in range(1, k) if phrase[:j] in slot.suffixes}
        for later in slots[i + 1 :]:
            if not positions:
                break
            # ... and ends inside an element of a later slot ...
            if any(phrase[p:] in later.prefixes for p in positions):
                return True
            # ... or goes through whole elements (or skips an empty one) on the way.
            grown = {
                p + m for p in positions for m in range(1, k - p) if phrase[p : p + m] in later.full
            }
            positions = grown | (positions if later.optional else set())
    return False


def find_in_inventory(
    phrases: Iterable[str], inventory_: dict[tuple[str, str], list[Template]] | None = None
) -> dict[str, tuple[str, str, str]]:
    """The ``phrases`` that some sentence of the grammar contains (compared in
    :func:`normalize`'s form, as whole words), each with the first ``(category, affordance,
    mood)`` that can say it. Exact over the whole product of slots, without listing its
    sentences: a phrase occurs inside one slot's string or runs from the end of one slot's
    string through whole strings of the next slots into the start of a later one."""
    wanted = {}
    for p in phrases:
        words = tuple(normalize(p).split())
        if not words:
            raise ValueError(f"cannot look for an empty phrase ({p!r})")
        wanted[p] = words
    table = inventory() if inventory_ is None else inventory_
    cache: dict[int, _Slot] = {}
    found: dict[str, tuple[str, str, str]] = {}
    for (category, affordance), temps in table.items():
        for t in temps:
            slots = []
            for strings in t.slots:  # templates share their verb phrases and affixes
                if id(strings) not in cache:
                    cache[id(strings)] = _Slot(strings)
                slots.append(cache[id(strings)])
            vocabulary = set().union(*(s.vocabulary for s in slots))
            for p, words in wanted.items():
                if p not in found and vocabulary.issuperset(words) and _occurs(words, slots):
                    found[p] = (category, affordance, t.mood)
    return found


# ---------------------------------------------------------------------------------------------
# Open-set names.

_IRREGULAR = {
    "bear": ("bore", "borne", "born"),
    "hear": ("heard",),
    "take a seat": ("took a seat", "taken a seat"),
    "clothe": ("clad",),
}


def _inflections(word: str) -> list[str]:
    """Regex alternatives for ``word``'s inflections and the -able adjective ("pourable")."""
    if " " in word:
        head, _, rest = word.partition(" ")
        return [f"{h} {re.escape(rest)}" for h in _inflections(head)] + [
            re.escape(w) for w in _IRREGULAR.get(word, ())
        ]
    stem = word[:-1] if word.endswith("e") else word
    double = word + word[-1] if re.search(r"[^aeiou][aeiou][bdgmnprt]$", word) else word
    forms = {word, word + "s", word + "es", stem + "ed", stem + "ing", stem + "able"}
    forms |= {double + "ed", double + "ing", double + "able", stem + "er", stem + "ers"}
    forms |= set(_IRREGULAR.get(word, ()))
    return sorted((re.escape(f) for f in forms), key=len, reverse=True)


def open_name_pattern() -> re.Pattern[str]:
    """A case-insensitive pattern matching any of OpenAD's open-set names as a whole word,
    in any inflection ("push", "pushes", "pushed", "pushing", "pushable")."""
    alts = [a for name in OPENAD_OPEN_NAMES for a in _inflections(name)]
    return re.compile(r"(?<![a-z'])(?:" + "|".join(alts) + r")(?![a-z])", re.IGNORECASE)


_OPEN_NAMES = open_name_pattern()
# The single-word names' forms, to look up word by word (much faster than the pattern).
_OPEN_WORDS = frozenset(
    re.sub(r"\\(.)", r"\1", f)
    for name in OPENAD_OPEN_NAMES
    if " " not in name
    for f in _inflections(name)
)
_OPEN_PHRASES = re.compile(
    r"(?<![a-z'])(?:"
    + "|".join(a for name in OPENAD_OPEN_NAMES if " " in name for a in _inflections(name))
    + r")(?![a-z])",
    re.IGNORECASE,
)


def contains_open_name(text: str) -> str | None:
    """The first open-set name (or inflection) in ``text`` as a whole word, or None: the
    words of :func:`open_name_pattern`."""
    for word in re.findall(r"[a-z]+", text.lower()):
        if word in _OPEN_WORDS:
            return word
    m = _OPEN_PHRASES.search(text)
    return m.group(0).lower() if m else None


# ---------------------------------------------------------------------------------------------
# Sampling with surface noise.

_KEY_NEIGHBOURS = {
    "a": "sqw", "b": "vn", "c": "xv", "d": "sf", "e": "wr", "f": "dg", "g": "fh", "h": "gj",
    "i": "uo", "j": "hk", "k": "jl", "l": "k", "m": "n", "n": "bm", "o": "ip", "p": "o",
    "r": "et", "s": "ad", "t": "ry", "u": "yi", "v": "cb", "w": "qe", "y": "tu",
}  # fmt: skip


def _typo(word: str, rng: np.random.Generator) -> str:
    """One keyboard slip in ``word``: two letters swapped, one dropped, doubled or hit next to
    its key."""
    i = int(rng.integers(1, len(word) - 1))
    kind = int(rng.integers(4))
    if kind == 0:
        return word[:i] + word[i + 1] + word[i] + word[i + 2 :]
    if kind == 1:
        return word[:i] + word[i + 1 :]
    if kind == 2:
        return word[:i] + word[i] + word[i:]
    near = _KEY_NEIGHBOURS.get(word[i], word[i])
    return word[:i] + near[int(rng.integers(len(near)))] + word[i + 1 :]


def _add_typos(text: str, rng: np.random.Generator, count: int) -> str:
    words = text.split(" ")
    candidates = [i for i, w in enumerate(words) if len(w) >= 4 and w.isalpha()]
    for i in rng.permutation(candidates)[:count]:
        slip = _typo(words[int(i)], rng)
        if contains_open_name(slip) is None:  # a slip never spells an open-set name
            words[int(i)] = slip
    return " ".join(words)


def _surface(text: str, mood: str, rng: np.random.Generator, typo_prob: float) -> str:
    if typo_prob > 0 and rng.random() < typo_prob:
        text = _add_typos(text, rng, 1 + int(rng.random() < 0.3))
    r = rng.random()
    if r < 0.5:
        pass  # all lower case, as most people type to a robot
    elif r < 0.9:
        text = text[0].upper() + text[1:]
    elif r < 0.95:
        text = re.sub(r"\bi\b", "I", text[0].upper() + text[1:])
    else:
        text = text.upper()
    ends = {
        "imperative": ("", "", ".", "!", "..."),
        "question": ("", "?", "?", "??", " ?"),
        "indirect": ("", "", ".", "...", "!"),
    }[mood]
    if mood == "imperative" and re.match(r"(?i)(can|could|would|will) you\b", text):
        ends = ("", "?", "?", ".")
    return text.rstrip(",") + ends[int(rng.integers(len(ends)))]


def make_natural_instruction(
    category: str,
    affordance: str,
    rng: np.random.Generator,
    *,
    part_prob: float = 0.3,
    unnamed_prob: float = 0.3,
    typo_prob: float = 0.15,
    affix_prob: float = 0.5,
) -> str:
    """A random instruction asking for ``affordance`` on a ``category`` object, as a person
    might type it.

    ``part_prob``: the share that names the part carrying the affordance (where the category
    has one); ``unnamed_prob``: the share that leaves the object unnamed ("it", "this thing");
    ``typo_prob``: the share with one or two keyboard slips; ``affix_prob``: the share with a
    politeness or filler prefix or suffix. The mood (command, question, indirect request) is
    uniform.
    """
    _check_affordance(category, affordance)
    for name, value in (
        ("part_prob", part_prob),
        ("unnamed_prob", unnamed_prob),
        ("typo_prob", typo_prob),
        ("affix_prob", affix_prob),
    ):
        if not 0.0 <= value <= 1.0:
            raise ValueError(f"{name} must be in [0, 1], got {value}")
    named = rng.random() >= unnamed_prob
    objects = _object_phrases(category, named)
    obj = objects[int(rng.integers(len(objects)))]
    with_part = bool(_part_words(category, affordance)) and rng.random() < part_prob
    mood = MOODS[int(rng.integers(len(MOODS)))]
    if mood == "indirect" and rng.random() < 0.15:
        goals = _GOALS[affordance]
        core = goals[int(rng.integers(len(goals)))].format(o=obj)
    else:
        vps = list(_verb_phrases(category, affordance, obj, with_part))
        if not vps:  # every part phrase needs a particle the pronoun cannot take
            vps = list(_verb_phrases(category, affordance, obj, False))
        vp = vps[int(rng.integers(len(vps)))]
        frames = _FRAMES[mood]
        core = frames[int(rng.integers(len(frames)))].format(vp=vp, ger=_gerund(vp))
    prefix = suffix = ""
    if rng.random() < affix_prob:
        prefix = _PREFIXES[mood][int(rng.integers(len(_PREFIXES[mood])))]
    if rng.random() < affix_prob:
        suffix = _SUFFIXES[mood][int(rng.integers(len(_SUFFIXES[mood])))]
    text = " ".join(w for w in (prefix, core, suffix) if w)
    return _surface(text, mood, rng, typo_prob)
