"""Wiping: does the eraser go where the marks are? Per policy.

Contact success on wiping needs 95 % of the commanded marks erased, and the marks are drawn at random places
in their region each episode. This runs each given LeRobot policy directory (a ``lerobot-train`` checkpoint
or a ``vital_steered`` policy) for whole episodes from the same seeds and reports, on the side the eraser
first touched, how much of the ink it pressed over, how much of the ink left at the end it never pressed
over and how much of that lies between its strokes, how much of the marks' extent its pressing missed,
how long it stayed off the board after its last press (and, for a steered policy, how many of its
candidates would have brought the eraser back down to the board then, and how often it chose one), and
whether the pressed area follows the marks from episode to episode (rank correlation of the marks'
centroid with the pressed cells' centroid). ``--experts good`` adds the scripted expert, which plans
its rows from the marks, as the reference row.

    python benchmarks/bench_coverage.py --episodes=20 --experts good \\
        --policy_path checkpoints/vital_sim/wipe/base_policy checkpoints/vital_sim/wipe \\
        --policy_name base vital
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path


def main() -> None:
    from lerobot_vital.experiment.diagnostics import (
        add_policy_and_expert_arguments,
        cell,
        coverage_episode,
        expert_runs,
        parse_policy_and_expert_arguments,
        print_markdown_table,
        run_policies,
        summarise_coverage,
        write_policy_results,
    )

    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    add_policy_and_expert_arguments(parser, str(Path(__file__).parent / "results" / "coverage.json"))
    args = parse_policy_and_expert_arguments(parser, "wipe")

    runs = expert_runs(args.experts) + args.policy_runs
    started = time.perf_counter()
    episodes = run_policies("wipe", runs, coverage_episode, args.episodes, args.seed, args.image_size)
    results = {n: {"summary": summarise_coverage(e), "episodes": e} for n, e in episodes.items()}

    print(f"\nwipe, {args.episodes} episodes per policy, seeds {args.seed}+")
    header = [
        "policy",
        "success %",
        "pressed on the board %",
        "marks erased %",
        "marks pressed over %",
        "ink left never pressed over %",
        "ink left between the strokes %",
        "marks' extent missed x / y (cm)",
        "centroid rank correlation x / y",
        "median centroid offset x / y (cm)",
        "median steps off the board after the last press",
        "lifted after a press: candidates reaching the board % (chosen %)",
        "steps offering one % (chosen then %)",
    ]
    rows = []
    for name, r in results.items():
        s = r["summary"]
        rows.append(
            [
                name,
                cell(s["success_pct"], ".0f"),
                cell(s["pressed_pct"], ".0f"),
                cell(s["mean_erased_pct"]),
                cell(s["mean_ink_swept_pct"]),
                cell(s["mean_left_unswept_pct"]),
                cell(s["mean_left_inside_pressed_box_pct"]),
                f"{cell(s['mean_x_extent_missed_cm'])} / {cell(s['mean_y_extent_missed_cm'])}",
                f"{cell(s['centroid_x_rank_correlation'], '.2f')} / {cell(s['centroid_y_rank_correlation'], '.2f')}",
                f"{cell(s['median_centroid_x_offset_cm'])} / {cell(s['median_centroid_y_offset_cm'])}",
                cell(s["median_off_board_after_last_press"], ".0f"),
                f"{cell(s['mean_hover_candidates_reaching_pct'])} ({cell(s['mean_hover_chosen_reaching_pct'])})",
                f"{cell(s['hover_steps_offering_a_return_pct'])} ({cell(s['return_chosen_when_offered_pct'])})",
            ]
        )
    print_markdown_table(header, rows)
    write_policy_results(args, args.episodes, time.perf_counter() - started, results)


if __name__ == "__main__":
    main()
