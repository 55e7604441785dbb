import pytest

from lerobot_vital.steering.phases import PhaseTracker, dump_phase_plans, load_phase_plans, parse_phase_plan

PIPETTE = {
    "instruction": "transfer the liquid to the yellow cup and return",
    "phases": [
        {
            "visual": "transfer the liquid to the yellow cup",
            "tactile": "grasp lightly",
            "advance": {"visual_threshold": 0.7},
        },
        {
            "visual": "transfer the liquid to the yellow cup",
            "tactile": "grasp heavily",
            "advance": {"hold_steps": 40},
        },
        {"visual": "put the dropper back to the red cup", "tactile": "grasp lightly"},
    ],
}


def test_switch_at_threshold_then_hold():
    tr = PhaseTracker(parse_phase_plan(PIPETTE))
    assert not tr.update(0.69, 8) and tr.index == 0
    assert tr.update(0.70, 8) and tr.index == 1 and tr.phase.tactile == "grasp heavily"
    # held for 40 env steps whatever the visual reward says: 5 chunks of 8
    switches = [tr.update(0.99, 8) for _ in range(5)]
    assert switches == [False, False, False, False, True]
    assert tr.index == 2 and tr.phase.visual == "put the dropper back to the red cup"
    assert not tr.update(1.0, 8) and tr.index == 2  # the last phase never advances
    tr.reset()
    assert tr.index == 0 and tr.steps_in_phase == 0


def test_default_threshold_for_unspecified_phase():
    plan = parse_phase_plan(
        {"instruction": "x", "phases": [{"visual": "a", "tactile": "b"}, {"visual": "c", "tactile": "d"}]},
        default_threshold=0.6,
    )
    assert plan.phases[0].visual_threshold == 0.6 and plan.phases[1].visual_threshold is None


@pytest.mark.parametrize(
    "plan, match",
    [
        ({"instruction": "x", "phases": []}, "non-empty"),
        ({"instruction": "x"}, "non-empty"),
        ({"instruction": "x", "phases": [{"visual": "a", "tactile": "b", "colour": 1}]}, "colour"),
        ({"instruction": "x", "phases": [{"visual": "a", "tactile": "b", "advance": {"after": 3}}]}, "after"),
        ({"instruction": "x", "steps": 3, "phases": [{"visual": "a", "tactile": "b"}]}, "steps"),
        ({"instruction": "x", "phases": [{"visual": "a"}]}, "tactile"),
    ],
)
def test_bad_plans_name_the_key(plan, match):
    with pytest.raises(ValueError, match=match):
        parse_phase_plan(plan)


def test_yaml_round_trip(tmp_path):
    plans = {PIPETTE["instruction"]: parse_phase_plan(PIPETTE)}
    dump_phase_plans(plans, tmp_path / "p.yaml", task="pipette")
    assert load_phase_plans(tmp_path / "p.yaml") == plans


def test_shipped_plans_load():
    from pathlib import Path

    root = Path(__file__).parents[2] / "configs" / "phase_plans"
    files = sorted(root.glob("*.yaml"))
    assert {f.stem for f in files} >= {"wipe", "insertion", "pipette"}
    for f in files:
        plans = load_phase_plans(f)
        assert len(plans) == 2  # one plan per goal
    pipette = load_phase_plans(root / "pipette.yaml")
    plan = pipette["transfer the liquid to the blue cup and return"]
    assert [p.tactile for p in plan.phases] == ["grasp lightly", "grasp heavily", "grasp lightly"]
    assert plan.phases[1].hold_steps == 40
