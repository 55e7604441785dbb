"""Insertion: how well aligned is the held peg when it comes down on a hole? Per policy.

Contact success on insertion needs the peg inside a hole with 0.5 mm of clearance each side. This runs each
given LeRobot policy directory (a ``lerobot-train`` checkpoint or a ``vital_steered`` policy) for whole
episodes from the same seeds and reports, per episode, the lateral offset of the peg's axis from the hole
it first comes down on (its bottom within 2 mm of the fixture top), the best offset while it hovers within
1 cm, how close the held peg came to the commanded hole at any height (the carry), the steps it spent
jammed while held, and whether it went in; then per policy the shares that grasped, came down on a hole
(the commanded one) and inserted, the attempts' median offset and the share of them within the
clearance and within the task's alignment tolerance. ``--experts`` adds the scripted expert's qualities as
reference rows (``good`` aligns to about 0.3 mm, ``misaligned`` misses by 2.5-4 mm), each also with the
Gaussian translation-action noise of ``--expert_noise`` (how precise a policy must be for the expert's own
closed loop to still insert) and with every closing gripper command replaced by each of ``--expert_grip``
(the grip the peg needs).

    python benchmarks/bench_alignment.py --episodes=10 --experts good misaligned \\
        --policy_path <run>/checkpoints/004000/pretrained_model
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path


def main() -> None:
    from lerobot_vital.experiment.diagnostics import (
        add_policy_and_expert_arguments,
        alignment_episode,
        cell,
        expert_runs,
        parse_policy_and_expert_arguments,
        print_markdown_table,
        run_policies,
        summarise_alignment,
        write_policy_results,
    )

    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--expert_noise",
        nargs="*",
        type=float,
        default=[0.0],
        help="translation-action noise std per expert row",
    )
    parser.add_argument(
        "--expert_grip",
        nargs="*",
        type=float,
        default=[],
        help="constant closing gripper commands per expert row",
    )
    add_policy_and_expert_arguments(parser, str(Path(__file__).parent / "results" / "alignment.json"))
    args = parse_policy_and_expert_arguments(parser, "insertion")

    runs = expert_runs(args.experts, action_noise=args.expert_noise, grip=args.expert_grip or [None])
    runs += args.policy_runs
    started = time.perf_counter()
    episodes = run_policies("insertion", runs, alignment_episode, args.episodes, args.seed, args.image_size)
    results = {n: {"summary": summarise_alignment(e), "episodes": e} for n, e in episodes.items()}

    print(f"\ninsertion, {args.episodes} episodes per policy, seeds {args.seed}+")
    header = [
        "policy",
        "grasped %",
        "came down on a hole % (the commanded one)",
        "median offset there (mm)",
        "within clearance %",
        "within 1.5 mm %",
        "median best hover offset (mm)",
        "held peg's closest to the commanded hole (cm)",
        "median jammed steps",
        "inserted %",
    ]
    rows = []
    for name, r in results.items():
        s = r["summary"]
        rows.append(
            [
                name,
                f"{s['grasped_pct']:.0f}",
                f"{s['attempted_pct']:.0f} ({s['attempt_at_goal_hole_pct']:.0f})",
                cell(s["median_attempt_offset_mm"]),
                cell(s["attempts_within_clearance_pct"], ".0f"),
                cell(s["attempts_within_align_tolerance_pct"], ".0f"),
                cell(s["median_best_hover_offset_mm"]),
                cell(s["median_closest_to_goal_cm"]),
                f"{s['median_jammed_steps']:.0f}",
                f"{s['inserted_pct']:.0f}",
            ]
        )
    print_markdown_table(header, rows)
    write_policy_results(args, args.episodes, time.perf_counter() - started, results)


if __name__ == "__main__":
    main()
