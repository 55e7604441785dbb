import json
import shutil

import pytest
import torch
import yaml

from lerobot_vital.scripts.plan_phases import (
    PlanPhasesConfig,
    build_messages,
    load_generator,
    make_plan,
    parse_plan_response,
    plan_to_yaml,
)
from lerobot_vital.steering.phases import parse_phase_plan
from lerobot_vital.verifiers.task_texts import DEFAULT_PHASE_PLANS

PIPETTE = "transfer the liquid to the yellow cup and return"


def test_builtin_plan_yaml_matches_phase_plan_format(tmp_path):
    plan = make_plan(PlanPhasesConfig(instruction=PIPETTE, builtin=True))
    text = plan_to_yaml(plan)
    assert text.splitlines()[2] == (
        '  - {visual: "transfer the liquid to the yellow cup", tactile: "grasp lightly", '
        "advance: {visual_threshold: 0.7}}"
    )
    parsed = parse_phase_plan(yaml.safe_load(text))
    assert [p.tactile for p in parsed.phases] == ["grasp lightly", "grasp heavily", "grasp lightly"]
    assert parsed.phases[1].hold_steps == 40 and parsed.phases[0].visual_threshold == 0.7


def test_parse_model_answer_with_surrounding_text():
    answer = 'Sure! {"phases": [{"visual": "open the drawer", "tactile": "grasp lightly"}, ' + (
        '{"visual": "the drawer is open", "tactile": "pull firmly"}]} Done.'
    )
    plan = parse_plan_response(answer, "open the drawer")
    assert plan["phases"][0]["advance"] == {"visual_threshold": 0.7}  # non-final phase gets the default rule
    assert "advance" not in plan["phases"][1]
    with pytest.raises(ValueError, match="could not parse"):
        parse_plan_response("no json here", "x")
    with pytest.raises(ValueError, match=r"phases\[0\].tactile"):
        parse_plan_response('{"phases": [{"visual": "a", "tactile": ""}]}', "x")


def test_prompt_uses_paper_plans_as_examples():
    messages = build_messages("wipe the table")
    assert messages[-1]["content"] == "Instruction: wipe the table"
    answers = [json.loads(m["content"]) for m in messages if m["role"] == "assistant"]
    assert answers[-1]["phases"] == DEFAULT_PHASE_PLANS[PIPETTE]["phases"]


def test_fake_generator_and_missing_model():
    cfg = PlanPhasesConfig(instruction="open the drawer")
    plan = make_plan(
        cfg, generate=lambda m: '{"phases": [{"visual": "the drawer is open", "tactile": "pull"}]}'
    )
    assert plan == {
        "instruction": "open the drawer",
        "phases": [{"visual": "the drawer is open", "tactile": "pull"}],
    }
    with pytest.raises(ValueError, match="--model"):
        make_plan(cfg)
    with pytest.raises(RuntimeError, match="--model"):
        make_plan(PlanPhasesConfig(model="/nonexistent/model"))


def test_tiny_random_causal_lm_runs_through_transformers(tiny_text_encoder_dir, tmp_path):
    from transformers import AutoTokenizer, LlamaConfig, LlamaForCausalLM

    shutil.copytree(tiny_text_encoder_dir, tmp_path / "lm")
    for f in ("config.json", "model.safetensors"):
        (tmp_path / "lm" / f).unlink()
    tokenizer = AutoTokenizer.from_pretrained(tmp_path / "lm")
    torch.manual_seed(0)
    config = LlamaConfig(
        vocab_size=len(tokenizer),
        hidden_size=16,
        intermediate_size=32,
        num_hidden_layers=1,
        num_attention_heads=2,
        num_key_value_heads=2,
        max_position_embeddings=2048,
        pad_token_id=tokenizer.pad_token_id,
        eos_token_id=tokenizer.sep_token_id,
    )
    LlamaForCausalLM(config).save_pretrained(tmp_path / "lm")
    generate = load_generator(str(tmp_path / "lm"), "cpu", max_new_tokens=4, local_files_only=True)
    answer = generate(build_messages("open the drawer"))
    assert isinstance(answer, str)
    with pytest.raises(ValueError, match="could not parse"):
        parse_plan_response(answer, "open the drawer")  # random weights: no plan, and a clear error
