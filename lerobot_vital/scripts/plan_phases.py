"""``lerobot-vital-plan-phases``: decompose an instruction into phase objectives with an instruction-tuned LM.

    lerobot-vital-plan-phases --instruction "transfer the liquid to the yellow cup and return" \\
        --model Qwen/Qwen2.5-1.5B-Instruct --output configs/phase_plans/my_plan.yaml

The paper does this offline with a VLM (Sec. 4.3). The model (a transformers causal LM given by local path or
Hub id) is prompted with the paper's three plans as examples and asked for JSON; the answer is validated and
written in the steered policy's phase-plan format:

    instruction: "transfer the liquid to the yellow cup and return"
    phases:
      - {visual: "transfer the liquid to the yellow cup", tactile: "grasp lightly", advance: {visual_threshold: 0.7}}
      - {visual: "transfer the liquid to the yellow cup", tactile: "grasp heavily", advance: {hold_steps: 40}}
      - {visual: "put the dropper back to the red cup", tactile: "grasp lightly"}

``--builtin true`` writes the paper's own plan for its six instructions without a model.
"""

import json
import logging
import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import draccus

from lerobot_vital.scripts._cli import run_cli
from lerobot_vital.verifiers.task_texts import DEFAULT_PHASE_PLANS

logger = logging.getLogger(__name__)

SYSTEM_PROMPT = (
    "You plan robot manipulation tasks. Split the instruction into phases. Each phase has a visual objective "
    "(a short sentence a camera-based reward model can check: where the robot and objects should be) and a "
    "tactile objective (a short phrase describing the desired contact, e.g. 'grasp lightly', 'grasp heavily', "
    "'wipe the board', 'insert the peg'). Every phase except the last has an advance rule: "
    '{"visual_threshold": 0.7} (advance when the visual reward passes it) or {"hold_steps": N} (advance after N '
    'steps). Answer with JSON only: {"phases": [{"visual": ..., "tactile": ..., "advance": ...}, ...]}.'
)

EXAMPLE_INSTRUCTIONS = (
    "wipe the orange marks",
    "the robot inserts the purple peg into the top left corner of the tabletop",
    "transfer the liquid to the yellow cup and return",
)


@dataclass
class PlanPhasesConfig:
    """Write a phase plan (YAML) for one instruction."""

    #: the task instruction to decompose.
    instruction: str = "transfer the liquid to the blue cup and return"
    #: transformers instruction-tuned causal LM (local directory or Hub id); "" = none (needs --builtin).
    model: str = ""
    #: where the YAML plan goes.
    output: str = "outputs/phase_plans/plan.yaml"
    #: use the paper's plan when the instruction is one of its tasks, without a model.
    builtin: bool = False
    #: advance threshold given to a non-final phase whose answer has no advance rule.
    default_threshold: float = 0.7
    max_new_tokens: int = 384
    device: str = "cpu"
    #: only read local files (no Hub access).
    local_files_only: bool = True


def build_messages(instruction: str) -> list[dict[str, str]]:
    """Chat messages: the format, the paper's plans as worked examples, then the instruction."""
    messages = [{"role": "system", "content": SYSTEM_PROMPT}]
    for ex in EXAMPLE_INSTRUCTIONS:
        plan = DEFAULT_PHASE_PLANS[ex]
        messages.append({"role": "user", "content": f"Instruction: {ex}"})
        messages.append({"role": "assistant", "content": json.dumps({"phases": plan["phases"]})})
    messages.append({"role": "user", "content": f"Instruction: {instruction}"})
    return messages


def parse_plan_response(text: str, instruction: str, default_threshold: float = 0.7) -> dict[str, Any]:
    """The first JSON object with a ``phases`` list in ``text``, validated, as a plan dict."""
    decoder = json.JSONDecoder()
    data = None
    for match in re.finditer(r"\{", text):
        try:
            obj, _ = decoder.raw_decode(text[match.start() :])
        except json.JSONDecodeError:
            continue
        if isinstance(obj, dict) and isinstance(obj.get("phases"), list):
            data = obj
            break
    if data is None:
        raise ValueError(
            f"could not parse a JSON object with a 'phases' list from the model's answer: {text[:300]!r}"
        )
    phases = []
    for i, ph in enumerate(data["phases"]):
        if not isinstance(ph, dict):
            raise ValueError(f"phases[{i}] is not an object: {ph!r}")
        for key in ("visual", "tactile"):
            if not isinstance(ph.get(key), str) or not ph[key].strip():
                raise ValueError(f"phases[{i}].{key} must be a non-empty string, got {ph.get(key)!r}")
        out: dict[str, Any] = {"visual": ph["visual"].strip(), "tactile": ph["tactile"].strip()}
        adv = ph.get("advance") or {}
        if i < len(data["phases"]) - 1:
            if "hold_steps" in adv:
                out["advance"] = {"hold_steps": int(adv["hold_steps"])}
            else:
                out["advance"] = {"visual_threshold": float(adv.get("visual_threshold", default_threshold))}
        phases.append(out)
    if not phases:
        raise ValueError("the model's answer has an empty 'phases' list")
    return {"instruction": instruction, "phases": phases}


def plan_to_yaml(plan: dict[str, Any]) -> str:
    """The plan in the phase-plan YAML layout (one flow mapping per phase)."""

    def flow(d: dict[str, Any]) -> str:
        items = []
        for k, v in d.items():
            items.append(f"{k}: {flow(v) if isinstance(v, dict) else json.dumps(v)}")
        return "{" + ", ".join(items) + "}"

    lines = [f"instruction: {json.dumps(plan['instruction'])}", "phases:"]
    lines += [f"  - {flow(ph)}" for ph in plan["phases"]]
    return "\n".join(lines) + "\n"


def load_generator(
    model: str, device: str, max_new_tokens: int, local_files_only: bool
) -> Callable[[list[dict[str, str]]], str]:
    """A function chat messages -> generated text, backed by a transformers causal LM."""
    from transformers import AutoModelForCausalLM, AutoTokenizer

    try:
        tokenizer = AutoTokenizer.from_pretrained(model, local_files_only=local_files_only)
        lm = AutoModelForCausalLM.from_pretrained(model, local_files_only=local_files_only).to(device).eval()
    except (OSError, ValueError) as e:
        raise RuntimeError(
            f"--model {model!r}: cannot load an instruction-tuned causal LM ({type(e).__name__}: {str(e)[:200]}). "
            "Give a local model directory (no Hub access here), or use --builtin true for the paper's tasks."
        ) from e

    def generate(messages: list[dict[str, str]]) -> str:
        import torch

        if getattr(tokenizer, "chat_template", None):
            prompt = tokenizer.apply_chat_template(messages, tokenize=False, add_generation_prompt=True)
        else:
            prompt = "\n\n".join(f"{m['role']}: {m['content']}" for m in messages) + "\n\nassistant:"
        enc = tokenizer(prompt, return_tensors="pt").to(device)
        inputs = {k: enc[k] for k in ("input_ids", "attention_mask") if k in enc}
        with torch.no_grad():
            out = lm.generate(**inputs, max_new_tokens=max_new_tokens, do_sample=False)
        return tokenizer.decode(out[0, inputs["input_ids"].shape[1] :], skip_special_tokens=True)

    return generate


def make_plan(
    cfg: PlanPhasesConfig, generate: Callable[[list[dict[str, str]]], str] | None = None
) -> dict[str, Any]:
    if cfg.builtin:
        if cfg.instruction not in DEFAULT_PHASE_PLANS:
            raise ValueError(
                f"--builtin: no built-in plan for {cfg.instruction!r}; known: {sorted(DEFAULT_PHASE_PLANS)}"
            )
        return DEFAULT_PHASE_PLANS[cfg.instruction]
    if generate is None:
        if not cfg.model:
            raise ValueError(
                "--model is empty: give an instruction-tuned transformers model (path or id), or --builtin true"
            )
        generate = load_generator(cfg.model, cfg.device, cfg.max_new_tokens, cfg.local_files_only)
    answer = generate(build_messages(cfg.instruction))
    return parse_plan_response(answer, cfg.instruction, cfg.default_threshold)


@draccus.wrap()
def plan_phases(cfg: PlanPhasesConfig) -> dict[str, Any]:
    plan = make_plan(cfg)
    out = Path(cfg.output)
    out.parent.mkdir(parents=True, exist_ok=True)
    text = plan_to_yaml(plan)
    out.write_text(text)
    print(text, end="")
    logger.info("wrote %s", out)
    return plan


def main() -> None:
    run_cli(plan_phases, "lerobot-vital-plan-phases")


if __name__ == "__main__":
    main()
