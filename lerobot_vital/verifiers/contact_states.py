"""Contact states of the simulated benchmark and the language the tactile verifier is aligned to.

The recorded datasets carry a per-frame ``label.contact_state`` (int64). :data:`CONTACT_STATE_NAMES` maps the
integer to a name (position in the tuple = label value); when ``lerobot_vital.envs`` exposes its own enum
(``ContactState``), :func:`contact_state_names` takes the order from there instead, so the two cannot drift.

Two tables define the text side of the alignment:

* :data:`CONTACT_DESCRIPTIONS`: several descriptions of each state. They are the positives of that state in
  the contrastive loss; the other states' descriptions are its negatives.
* :data:`PHRASE_RELEVANCE`: for each phase-level tactile objective of the paper's tasks, how well each
  contact state satisfies it (1 = what the phrase asks for, 0 = the failure it should penalise). A state
  with relevance 1 also takes the phrase as a positive text; a ranking loss orders the cosines of every
  pair of states with different relevance. States missing from a phrase's table are not ranked for it.

| phrase          | ordering the verifier is trained to give                                  |
|-----------------|---------------------------------------------------------------------------|
| wipe the board  | firm > excessive > light > slipping > no_contact                          |
| insert the peg  | aligned > holding = light > no_contact > slipping = excessive > jammed    |
| grasp lightly   | holding > light > no_contact > firm > slipping > squeezing = excessive    |
| grasp heavily   | squeezing > firm > excessive > holding > light > no_contact = slipping    |
"""

from __future__ import annotations

import functools

CONTACT_STATE_NAMES: tuple[str, ...] = (
    "no_contact",
    "light",
    "firm",
    "excessive",
    "slipping",
    "aligned",
    "jammed",
    "squeezing",
    "holding",
)

#: states that only occur once the robot acts on a goal region (the board, the fixture's holes, a cup): an
#: episode that never shows one did not go to any goal, whatever its visual-success label says.
GOAL_REGION_STATES: tuple[str, ...] = ("light", "firm", "excessive", "aligned", "jammed", "squeezing")

CONTACT_DESCRIPTIONS: dict[str, tuple[str, ...]] = {
    "no_contact": ("no contact", "the gel is not touching anything", "the fingertip is in free air"),
    "light": (
        "light contact",
        "touching gently with too little pressure",
        "a faint imprint of light pressure",
    ),
    "firm": ("firm contact", "pressing firmly against the surface", "wiping with firm steady pressure"),
    "excessive": ("excessive pressure", "pressing far too hard", "a crushing excessive force"),
    "slipping": (
        "slipping contact",
        "the object is slipping in the grasp",
        "shear without grip, sliding away",
    ),
    "aligned": (
        "aligned insertion",
        "the peg slides into the hole smoothly",
        "the peg is centred on the hole",
    ),
    "jammed": (
        "jammed insertion",
        "the peg is stuck against the rim of the hole",
        "a misaligned peg on the edge",
    ),
    "squeezing": ("squeezing hard", "squeezing the dropper bulb firmly", "a strong squeezing grasp"),
    "holding": ("holding gently", "a light stable grasp on the dropper", "holding without squeezing"),
}

PHRASE_RELEVANCE: dict[str, dict[str, float]] = {
    "wipe the board": {"firm": 1.0, "excessive": 0.6, "light": 0.3, "slipping": 0.2, "no_contact": 0.0},
    "insert the peg": {
        "aligned": 1.0,
        "holding": 0.5,
        "light": 0.5,
        "no_contact": 0.3,
        "slipping": 0.1,
        "excessive": 0.1,
        "jammed": 0.0,
    },
    "grasp lightly": {
        "holding": 1.0,
        "light": 0.8,
        "no_contact": 0.4,
        "firm": 0.3,
        "slipping": 0.1,
        "squeezing": 0.0,
        "excessive": 0.0,
    },
    "grasp heavily": {
        "squeezing": 1.0,
        "firm": 0.8,
        "excessive": 0.6,
        "holding": 0.3,
        "light": 0.1,
        "no_contact": 0.0,
        "slipping": 0.0,
    },
}


@functools.cache
def contact_state_names() -> tuple[str, ...]:
    """Names indexed by the ``label.contact_state`` value: the env package's enum if it exists, else ours."""
    try:
        from lerobot_vital.envs.tasks import ContactState
    except Exception:  # the env package is optional here (it needs MuJoCo)
        return CONTACT_STATE_NAMES
    members = sorted(ContactState, key=lambda m: int(m.value))
    if [int(m.value) for m in members] != list(range(len(members))):
        raise ValueError("lerobot_vital.envs.ContactState values must be 0..K-1 to index label.contact_state")
    return tuple(m.name.lower() for m in members)


def validate_tables(names: tuple[str, ...] | list[str]) -> None:
    """Every contact state used for training must have descriptions."""
    missing = [n for n in names if n not in CONTACT_DESCRIPTIONS]
    if missing:
        raise KeyError(
            f"contact states {missing} have no entry in CONTACT_DESCRIPTIONS "
            f"(lerobot_vital/verifiers/contact_states.py); add descriptions for them"
        )
