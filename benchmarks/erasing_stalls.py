"""Where the erasing stops in wiping evaluations, episode by episode, and what the steering saw after.

Reads evaluations written by ``lerobot-vital-experiment`` (``<root>/wipe/<eval_name>``, whose episode logs
carry ``erased_trace``, the erased share every 10 steps): for each episode the step after which no more
marks were erased, the steps left, and over the steering steps from there the chosen candidate's visual
score, the candidates' spread and the edited chunk's tactile reward (above 0: the eraser on the board,
below: lifted). The summary covers the failed episodes that grasped the eraser.

    python benchmarks/erasing_stalls.py --eval <root>/wipe/eval --method vital \\
        --output benchmarks/results/diagnostics/erasing_stalls_wipe_vital.json
"""

from __future__ import annotations

import argparse
from pathlib import Path


def main() -> None:
    from lerobot_vital.experiment.diagnostics import (
        cell,
        episode_steering,
        erasing_stall,
        print_markdown_table,
        summarise_stalls,
        write_json,
    )
    from lerobot_vital.experiment.report import eval_episodes, mean_by_step, read_jsonl

    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--eval", nargs="+", required=True, help="evaluation folders (<root>/wipe/<eval_name>)"
    )
    parser.add_argument("--method", default="vital", help="method folder inside each evaluation")
    parser.add_argument("--output", default=None, help="JSON path (default: print only)")
    args = parser.parse_args()

    rows, logged = [], []
    for folder in args.eval:
        by_goal: dict[str, list[dict]] = {}
        for (goal, _), e in eval_episodes(folder, args.method).items():  # in each goal's log order
            by_goal.setdefault(goal, []).append(e)
        for goal, episodes in by_goal.items():
            trace = Path(folder) / args.method / f"{goal}.trace.jsonl"
            if any("erased_trace" not in e for e in episodes):
                raise ValueError(
                    f"{Path(folder) / args.method / f'{goal}.episodes.jsonl'}: episodes without erased_trace "
                    "(a wiping log from before the traces?)"
                )
            steering = episode_steering(read_jsonl(trace))
            if len(steering) != len(episodes):
                raise ValueError(
                    f"{trace}: {len(steering)} episodes of steering for {len(episodes)} logged (batch_size 1?)"
                )
            rows += [erasing_stall(e, t) for e, t in zip(episodes, steering, strict=True)]
            logged += episodes

    header = ["goal", "seed", "success", "erased", "stalled after step", "steps left", "chosen score",
              "spread", "tactile reward", "no-contact steps", "grasped steps"]  # fmt: skip
    print_markdown_table(
        header,
        [
            [
                r["goal"],
                r["seed"],
                "yes" if r["is_success"] else "no",
                cell(100 * r["erased"]),
                r["stall_step"],
                r["steps_after_stall"],
                cell(r["chosen_score"], ".2f"),
                cell(r["score_spread"], ".2f"),
                cell(r["tactile_reward"], ".2f"),
                r["no_contact_steps"],
                r["grasped_steps"],
            ]  # fmt: skip
            for r in rows
        ],
    )
    summary = summarise_stalls(rows)
    by_step = mean_by_step(logged, "erased")  # every episode, a completed one kept at its last value
    if by_step:
        print("\nmean erased by step (%): " + ", ".join(f"{k}: {v:.1f}" for k, v in by_step.items()))
    print(", ".join(f"{k}: {cell(v, '.2f') if isinstance(v, float) else v}" for k, v in summary.items()))
    if args.output:
        results = {"eval": args.eval, "method": args.method, "summary": summary, "erased_by_step": by_step}
        write_json(args.output, {**results, "episodes": rows})


if __name__ == "__main__":
    main()
