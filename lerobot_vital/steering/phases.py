"""Phase plans: an instruction split into phases, each with a visual and a tactile text objective.

A plan file is YAML, either one plan or several under ``plans`` (one per instruction of a task)::

    plans:
      - instruction: "transfer the liquid to the yellow cup and return"
        phases:
          - {visual: "transfer the liquid to the yellow cup", tactile: "grasp lightly",
             advance: {visual_threshold: 0.7}}
          - {visual: "transfer the liquid to the yellow cup", tactile: "grasp heavily",
             advance: {hold_steps: 40}}
          - {visual: "put the dropper back to the red cup", tactile: "grasp lightly"}

A phase advances either when the best candidate's visual reward passes ``visual_threshold`` or after
``hold_steps`` executed environment steps; the last phase never advances.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import yaml

_PHASE_KEYS = {"visual", "tactile", "advance"}
_ADVANCE_KEYS = {"visual_threshold", "hold_steps"}
_PLAN_KEYS = {"instruction", "phases"}


@dataclass(frozen=True)
class Phase:
    """One phase: what the imagined frames should look like and what the contact should feel like."""

    visual: str
    tactile: str
    visual_threshold: float | None = None
    hold_steps: int | None = None


@dataclass(frozen=True)
class PhasePlan:
    instruction: str
    phases: tuple[Phase, ...]


def _check_keys(obj: dict, allowed: set[str], where: str) -> None:
    if not isinstance(obj, dict):
        raise ValueError(f"{where}: expected a mapping, got {type(obj).__name__}")
    unknown = set(obj) - allowed
    if unknown:
        raise ValueError(f"{where}: unknown key(s) {sorted(unknown)}; allowed keys are {sorted(allowed)}")


def parse_phase_plan(obj: dict, default_threshold: float = 0.7, where: str = "plan") -> PhasePlan:
    """Validate one plan mapping. A non-final phase with no ``advance`` uses ``default_threshold``."""
    _check_keys(obj, _PLAN_KEYS, where)
    if "instruction" not in obj:
        raise ValueError(f"{where}: missing key 'instruction'")
    raw_phases = obj.get("phases")
    if not raw_phases:
        raise ValueError(f"{where} ({obj['instruction']!r}): 'phases' must be a non-empty list")
    phases = []
    for i, ph in enumerate(raw_phases):
        pw = f"{where}.phases[{i}]"
        _check_keys(ph, _PHASE_KEYS, pw)
        for key in ("visual", "tactile"):
            if not isinstance(ph.get(key), str) or not ph[key]:
                raise ValueError(f"{pw}: '{key}' must be a non-empty string")
        adv = ph.get("advance") or {}
        _check_keys(adv, _ADVANCE_KEYS, f"{pw}.advance")
        if len(adv) > 1:
            raise ValueError(f"{pw}.advance: give either 'visual_threshold' or 'hold_steps', not both")
        threshold, hold = adv.get("visual_threshold"), adv.get("hold_steps")
        is_last = i == len(raw_phases) - 1
        if not adv and not is_last:
            threshold = default_threshold
        if hold is not None and (not isinstance(hold, int) or hold < 1):
            raise ValueError(f"{pw}.advance.hold_steps: must be a positive integer, got {hold!r}")
        if threshold is not None and not 0.0 <= float(threshold) <= 1.0:
            raise ValueError(f"{pw}.advance.visual_threshold: must be in [0, 1], got {threshold!r}")
        phases.append(
            Phase(
                visual=ph["visual"],
                tactile=ph["tactile"],
                visual_threshold=None if threshold is None else float(threshold),
                hold_steps=hold,
            )
        )
    return PhasePlan(instruction=str(obj["instruction"]), phases=tuple(phases))


def load_phase_plans(path: str | Path, default_threshold: float = 0.7) -> dict[str, PhasePlan]:
    """Load a plan file into ``{instruction: PhasePlan}``."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"phase plan file not found: {path}")
    data = yaml.safe_load(path.read_text())
    if not isinstance(data, dict):
        raise ValueError(f"{path}: expected a mapping with 'plans' or 'instruction'/'phases'")
    if "plans" in data:
        _check_keys(data, {"plans", "task"}, str(path))
        raw = data["plans"]
        if not raw:
            raise ValueError(f"{path}: 'plans' must be a non-empty list")
    else:
        raw = [data]
    plans = [parse_phase_plan(p, default_threshold, f"{path}: plans[{i}]") for i, p in enumerate(raw)]
    return {p.instruction: p for p in plans}


def dump_phase_plans(plans: dict[str, PhasePlan], path: str | Path, task: str | None = None) -> None:
    """Write plans in the format ``load_phase_plans`` reads."""
    out = []
    for plan in plans.values():
        phases = []
        for ph in plan.phases:
            d: dict = {"visual": ph.visual, "tactile": ph.tactile}
            if ph.visual_threshold is not None:
                d["advance"] = {"visual_threshold": ph.visual_threshold}
            elif ph.hold_steps is not None:
                d["advance"] = {"hold_steps": ph.hold_steps}
            phases.append(d)
        out.append({"instruction": plan.instruction, "phases": phases})
    data: dict = {"plans": out}
    if task:
        data = {"task": task, **data}
    Path(path).write_text(yaml.safe_dump(data, sort_keys=False, width=110))


@dataclass
class PhaseTracker:
    """Phase state of one episode; ``update`` is called once per steering step."""

    plan: PhasePlan
    index: int = 0
    steps_in_phase: int = 0
    history: list[int] = field(default_factory=list)

    @property
    def phase(self) -> Phase:
        return self.plan.phases[self.index]

    def reset(self) -> None:
        self.index, self.steps_in_phase, self.history = 0, 0, []

    def update(self, best_visual_reward: float | None, executed_steps: int) -> bool:
        """Account for ``executed_steps`` env steps and maybe advance. Returns True on a phase switch."""
        self.steps_in_phase += executed_steps
        ph = self.phase
        advance = False
        if self.index < len(self.plan.phases) - 1:
            if ph.hold_steps is not None:
                advance = self.steps_in_phase >= ph.hold_steps
            elif ph.visual_threshold is not None and best_visual_reward is not None:
                advance = best_visual_reward >= ph.visual_threshold
        self.history.append(self.index)
        if advance:
            self.index += 1
            self.steps_in_phase = 0
        return advance
