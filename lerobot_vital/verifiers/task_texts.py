"""The paper's phase objectives for the three tasks (App. A), used to train and evaluate the verifiers.

``DEFAULT_PHASE_PLANS`` follows the steered policy's phase-plan layout (``instruction`` + ``phases`` of
``visual`` / ``tactile`` / ``advance``). ``GOAL_GROUPS`` lists visual objectives that exclude each other
(the two goals of a task): a frame that makes progress toward one is a negative for the others.
"""

from __future__ import annotations

from typing import Any

import numpy as np

PhaseDict = dict[str, Any]


def _single(instruction: str, visual: str, tactile: str) -> dict[str, Any]:
    return {"instruction": instruction, "phases": [{"visual": visual, "tactile": tactile}]}


def _pipette(cup: str) -> dict[str, Any]:
    visual = f"transfer the liquid to the {cup} cup"
    return {
        "instruction": f"{visual} and return",
        "phases": [
            {"visual": visual, "tactile": "grasp lightly", "advance": {"visual_threshold": 0.7}},
            {"visual": visual, "tactile": "grasp heavily", "advance": {"hold_steps": 40}},
            {"visual": "put the dropper back to the red cup", "tactile": "grasp lightly"},
        ],
    }


_INSERT = "the robot inserts the purple peg into the top {} corner of the tabletop"

DEFAULT_PHASE_PLANS: dict[str, dict[str, Any]] = {
    p["instruction"]: p
    for p in (
        _single("wipe the orange marks", "wipe the orange marks", "wipe the board"),
        _single("wipe the black marks", "wipe the black marks", "wipe the board"),
        _single(_INSERT.format("left"), _INSERT.format("left"), "insert the peg"),
        _single(_INSERT.format("right"), _INSERT.format("right"), "insert the peg"),
        _pipette("yellow"),
        _pipette("blue"),
    )
}

GOAL_GROUPS: list[list[str]] = [
    ["wipe the orange marks", "wipe the black marks"],
    [_INSERT.format("left"), _INSERT.format("right")],
    ["transfer the liquid to the yellow cup", "transfer the liquid to the blue cup"],
]


def plan_for(instruction: str, plans: dict[str, dict[str, Any]] | None = None) -> dict[str, Any]:
    """The phase plan of an instruction; an unknown instruction is one phase with itself as visual text."""
    plans = DEFAULT_PHASE_PLANS if plans is None else plans
    if instruction in plans:
        return plans[instruction]
    return {"instruction": instruction, "phases": [{"visual": instruction, "tactile": instruction}]}


def visual_stages(instruction: str, plans: dict[str, dict[str, Any]] | None = None) -> list[str]:
    """Distinct visual objectives of an instruction, in order (consecutive repeats merged)."""
    out: list[str] = []
    for ph in plan_for(instruction, plans)["phases"]:
        if not out or out[-1] != ph["visual"]:
            out.append(ph["visual"])
    return out


def stage_progress(progress, num_stages: int, stage: int):
    """Progress of visual stage ``stage`` when the episode's progress in [0, 1] spans all stages evenly: a
    float for a number, an array for an array."""
    out = np.clip(np.asarray(progress, np.float64) * num_stages - stage, 0.0, 1.0)
    return float(out) if out.ndim == 0 else out


def text_stage(text: str, plans: dict[str, dict[str, Any]] | None = None) -> tuple[int, int]:
    """(stage, number of stages) of a visual objective in the plan it belongs to: the pipette's transfer text
    is stage 0 of 2, its return text stage 1 of 2; a text of no multi-stage plan is stage 0 of 1."""
    plans = DEFAULT_PHASE_PLANS if plans is None else plans
    for instruction in plans:
        stages = visual_stages(instruction, plans)
        if text in stages:
            return stages.index(text), len(stages)
    return 0, 1


def stage_targets(
    progress: np.ndarray, texts: list[str], plans: dict[str, dict[str, Any]] | None = None
) -> np.ndarray:
    """The progress of each row's own visual stage (:func:`stage_progress`): ``progress`` (S, ...) of the
    whole task, ``texts`` (S,) the rows' visual objectives. What a text-conditioned progress score is
    trained to, so that a phase threshold on it reads the stage the text names."""
    progress = np.asarray(progress, np.float64)
    if len(texts) != len(progress):
        raise ValueError(f"texts: {len(texts)} for {len(progress)} rows of progress")
    out = np.empty_like(progress)
    for i, text in enumerate(texts):
        stage, num = text_stage(text, plans)
        out[i] = stage_progress(progress[i], num, stage)
    return out.astype(np.float32)


def rival_texts(text: str, groups: list[list[str]] | None = None) -> list[str]:
    """The other goals of the group ``text`` belongs to (empty if none)."""
    for group in GOAL_GROUPS if groups is None else groups:
        if text in group:
            return [t for t in group if t != text]
    return []


def rival_instructions(
    instruction: str, plans: dict[str, dict[str, Any]] | None = None, groups: list[list[str]] | None = None
) -> list[str]:
    """Instructions of the task's other goals: plans whose visual objectives differ from this one's only
    by rival goals (pipette: "... yellow cup and return" against "... blue cup and return").

    An instruction without a plan falls back to the rivals of the instruction text itself.
    """
    plans = DEFAULT_PHASE_PLANS if plans is None else plans
    if instruction not in plans:
        return rival_texts(instruction, groups)
    own = visual_stages(instruction, plans)
    out = []
    for other in plans:
        theirs = visual_stages(other, plans)
        if other == instruction or len(theirs) != len(own):
            continue
        diff = [(a, b) for a, b in zip(own, theirs, strict=True) if a != b]
        if diff and all(b in rival_texts(a, groups) for a, b in diff):
            out.append(other)
    return out


def task_family(instruction: str) -> str:
    """Short task name used to group episodes in reports: wipe, insertion, pipette or the instruction."""
    low = instruction.lower()
    if "wipe" in low:
        return "wipe"
    if "peg" in low or "insert" in low:
        return "insertion"
    if "liquid" in low or "dropper" in low or "pipette" in low:
        return "pipette"
    return instruction
