"""Pipette: where and why does the dropper fall out of the gripper? Per policy.

The pipette task is carried out with the dropper held lightly: the pads touch the bulb at one gripper command
(the contact command) and squeeze liquid out from another (the release command, at the task's
``RELEASE_FORCE``); the scripted expert holds between the two. This runs each given LeRobot policy
directory (a ``lerobot-train`` checkpoint or a ``vital_steered`` policy) for whole episodes from the same
seeds and reports the shares that grasped, lifted and dropped the dropper, the gripper commands of the
lifted steps against the contact and release commands, the commands at the drops and where the drops
happened. ``--experts`` adds the scripted expert as reference rows, each also with Gaussian noise of each
``--expert_grip_noise`` on its closing gripper commands (how steady a policy's grip must be).

    python benchmarks/bench_hold.py --episodes=20 --experts good --expert_grip_noise 0 0.02 0.04 \\
        --policy_path <run>/checkpoints/010000/pretrained_model
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path


def main() -> None:
    from lerobot_vital.experiment.diagnostics import (
        add_policy_and_expert_arguments,
        cell,
        expert_runs,
        hold_episode,
        parse_policy_and_expert_arguments,
        print_markdown_table,
        run_policies,
        summarise_hold,
        write_policy_results,
    )

    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--expert_grip_noise",
        nargs="*",
        type=float,
        default=[0.0],
        help="gripper-command noise std per expert row",
    )
    add_policy_and_expert_arguments(parser, str(Path(__file__).parent / "results" / "hold.json"))
    args = parse_policy_and_expert_arguments(parser, "pipette")

    runs = expert_runs(args.experts, grip_noise=args.expert_grip_noise)
    runs += args.policy_runs
    started = time.perf_counter()
    episodes = run_policies("pipette", runs, hold_episode, args.episodes, args.seed, args.image_size)
    results = {n: {"summary": summarise_hold(e), "episodes": e} for n, e in episodes.items()}

    first = next(iter(results.values()))["summary"]
    print(
        f"\npipette, {args.episodes} episodes per policy, seeds {args.seed}+; gripper command at contact "
        f"{first['contact_command']:.3f}, at the release force {first['release_command']:.3f}"
    )
    header = [
        "policy",
        "grasped %",
        "lifted %",
        "median lifted steps",
        "dropped % (drops)",
        "lifted command mean (s.d.)",
        "lifted steps below contact %",
        "lifted steps above release %",
        "command change between lifted steps, median",
        "changes over 0.05 %",
        "drops at a command below contact %",
        "median command at a drop",
        "drops within 5 cm of the red cup %",
        "reached a cup %",
    ]
    rows = []
    for name, r in results.items():
        s = r["summary"]
        mean = (
            "-"
            if s["held_command_mean"] is None
            else f"{s['held_command_mean']:.3f} ({s['held_command_std']:.3f})"
        )
        rows.append(
            [
                name,
                f"{s['grasped_pct']:.0f}",
                f"{s['lifted_pct']:.0f}",
                cell(s["median_lifted_steps"], ".0f"),
                f"{s['dropped_pct']:.0f} ({s['drops']})",
                mean,
                cell(s["held_below_contact_pct"]),
                cell(s["held_above_release_pct"]),
                cell(s["held_command_change_median"], ".3f"),
                cell(s["held_command_jumps_pct"]),
                cell(s["drops_at_or_after_command_below_contact_pct"], ".0f"),
                cell(s["median_drop_command"], ".3f"),
                cell(s["drops_within_5cm_of_red_cup_pct"], ".0f"),
                f"{s['reached_a_cup_pct']:.0f}",
            ]
        )
    print_markdown_table(header, rows)
    write_policy_results(args, args.episodes, time.perf_counter() - started, results)


if __name__ == "__main__":
    main()
