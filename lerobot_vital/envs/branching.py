"""Counterfactual branches of a simulated episode.

:class:`VitalSimEnv` is deterministic given its seed, so the state after any action prefix is rebuilt by a
seeded reset and a replay of the prefix. From there an alternative action sequence is executed and its
real outcome measured; the steering benchmarks use this to ask what a candidate or an edited chunk would
really have done (``benchmarks/bench_editing.py``, ``benchmarks/bench_selection.py``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from .tasks import ContactState

#: the contact state each task's tactile objective asks for while the task is under way
TARGET_CONTACT_STATE = {"wipe": "firm", "insertion": "aligned", "pipette": "squeezing"}


@dataclass
class Branch:
    """What one executed action sequence did: per step the observation after it, the info and the force
    of the task's main contact (wiping: eraser on board; otherwise the gel)."""

    observations: list[dict] = field(default_factory=list)
    infos: list[dict] = field(default_factory=list)
    forces: list[float] = field(default_factory=list)
    held: list[bool] = field(default_factory=list)
    start_progress: float = 0.0
    ended: bool = False

    @property
    def contact_states(self) -> list[str]:
        return [ContactState(i["contact_state"]).name.lower() for i in self.infos]

    def summary(self, target_state: str) -> dict:
        """Mean force, fraction of steps in ``target_state``, progress gained, held at the end."""
        if not self.infos:
            raise ValueError("an empty branch has no summary")
        return {
            "force": float(np.mean(self.forces)),
            "target_frac": float(np.mean([s == target_state for s in self.contact_states])),
            "d_progress": float(self.infos[-1]["progress"] - self.start_progress),
            "held": float(self.held[-1]),
        }


def main_contact_force(env) -> float:
    pairs = env.contact.pair_force
    return float(pairs["board"]) if "board" in pairs else float(env.contact.gel_force)


def replay(env, seed: int, goal: str, prefix: Sequence[np.ndarray]) -> tuple[dict, dict]:
    """Reset ``env`` with ``seed`` and ``goal`` and execute ``prefix``; returns the last (obs, info)."""
    obs, info = env.reset(seed=seed, options={"goal": goal})
    for i, action in enumerate(prefix):
        obs, _, terminated, truncated, info = env.step(action)
        if (terminated or truncated) and i < len(prefix) - 1:
            raise ValueError(f"the episode ended at step {i + 1} of a {len(prefix)}-step prefix")
    return obs, info


def execute(env, actions: Sequence[np.ndarray], start_info: dict) -> Branch:
    """Execute ``actions`` from the env's current state, stopping early if the episode ends."""
    branch = Branch(start_progress=float(start_info["progress"]))
    for action in actions:
        obs, _, terminated, truncated, info = env.step(action)
        branch.observations.append(obs)
        branch.infos.append(info)
        branch.forces.append(main_contact_force(env))
        branch.held.append(bool(env.task_logic.grasped))
        if terminated or truncated:
            branch.ended = True
            break
    return branch


def run_branch(
    env, seed: int, goal: str, prefix: Sequence[np.ndarray], actions: Sequence[np.ndarray]
) -> Branch:
    """Rebuild the state after ``prefix`` and execute ``actions`` there."""
    _, info = replay(env, seed, goal, prefix)
    return execute(env, actions, info)
