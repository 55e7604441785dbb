"""Pipette: does the first phase end where it should? Per policy and visual verifier.

ViTaL's pipette plan switches from "grasp lightly" to "grasp heavily" (and 40 steps later to the return)
once the visual reward of "transfer the liquid to the <goal> cup" passes 0.7: over the commanded cup with
the dropper in hand. This runs each given LeRobot policy directory (a ``lerobot-train`` checkpoint or a
``vital_steered`` policy) and scripted experts for whole episodes from the same seeds, scores the real front
frame of every steering step (every 8 steps) with each ``--visual_verifier``, and reports how often the first
phase passes, how often it passes while the dropper is not even lifted, or with the tip away from the cup,
and where. A steered policy's own rewards (the best candidate's imagined frame in the visual modes) are a further
scorer, ``policy``. ``--empty_handed`` adds each expert with its gripper never closing: it makes the same
moves without the dropper, so every pass it gets is false.

    python benchmarks/bench_phase_switch.py --episodes=20 --experts good --empty_handed \\
        --visual_verifier <root>/pipette/verifiers_demos/visual --policy_path <steered policy dir>
"""

from __future__ import annotations

import argparse
import functools
import time
from pathlib import Path


def main() -> None:
    from lerobot_vital.envs.tasks import PipetteTask
    from lerobot_vital.experiment.diagnostics import (
        add_policy_and_expert_arguments,
        cell,
        expert_runs,
        parse_policy_and_expert_arguments,
        phase_switch_episode,
        print_markdown_table,
        run_policies,
        summarise_phase_switch,
        write_policy_results,
    )
    from lerobot_vital.steering.phases import load_phase_plans
    from lerobot_vital.verifiers import load_visual_verifier

    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--visual_verifier", nargs="+", required=True, help="visual verifier dirs or specs to score with"
    )
    parser.add_argument("--phase_plan", default="configs/phase_plans/pipette.yaml")
    parser.add_argument("--threshold", type=float, default=0.7, help="the first phase's visual threshold")
    parser.add_argument(
        "--empty_handed", action="store_true", help="add every expert with its gripper never closing"
    )
    add_policy_and_expert_arguments(parser, str(Path(__file__).parent / "results" / "phase_switch.json"))
    args = parse_policy_and_expert_arguments(parser, "pipette")

    verifiers = {v: load_visual_verifier(v, device="cpu") for v in args.visual_verifier}
    plans = load_phase_plans(args.phase_plan)
    episode = functools.partial(
        phase_switch_episode, verifiers=verifiers, plans=plans, threshold=args.threshold
    )
    runs = expert_runs(args.experts, grip=[None, -1.0] if args.empty_handed else [None])
    runs += args.policy_runs
    started = time.perf_counter()
    episodes = run_policies("pipette", runs, episode, args.episodes, args.seed, args.image_size)
    reach_cm = 100 * PipetteTask.CUP_REACH
    results = {
        n: {"summary": summarise_phase_switch(e, reach_cm), "episodes": e} for n, e in episodes.items()
    }

    print(
        f"\npipette, {args.episodes} episodes per policy, seeds {args.seed}+; first phase passes at a visual "
        f"reward >= {args.threshold}; 'away' = tip more than {reach_cm:.1f} cm from the commanded cup"
    )
    header = [
        "policy",
        "scorer",
        "lifted %",
        "reached the commanded cup %",
        "passed %",
        "passed, dropper not lifted %",
        "passed, tip away from the cup %",
        "median pass step",
        "median tip to cup at the pass (cm)",
    ]
    rows = []
    for name, r in results.items():
        s = r["summary"]
        for scorer in r["episodes"][0]["scores"]:
            t = s[scorer]
            rows.append(
                [
                    name,
                    scorer,
                    f"{s['lifted_pct']:.0f}",
                    f"{s['reached_goal_cup_pct']:.0f}",
                    f"{t['passed_pct']:.0f}",
                    f"{t['passed_not_lifted_pct']:.0f}",
                    f"{t['passed_away_from_cup_pct']:.0f}",
                    cell(t["median_pass_step"], ".0f"),
                    cell(t["median_to_goal_cup_cm_at_pass"]),
                ]
            )
    print_markdown_table(header, rows)
    write_policy_results(
        args,
        args.episodes,
        time.perf_counter() - started,
        results,
        visual_verifiers=args.visual_verifier,
        threshold=args.threshold,
    )


if __name__ == "__main__":
    main()
