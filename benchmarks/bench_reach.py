"""Does the base policy reach the object? Closest approach of the gripper before the grasp, per checkpoint.

Every other stage of steering needs a base policy whose candidates grasp the object at least sometimes.
This runs each given LeRobot policy directory (a ``lerobot-train`` checkpoint or a ``vital_steered``
policy) in the simulated benchmark from the same seeds and reports, per episode, how close the gripper's
tool-centre point came to the object before the first grasp (horizontal distance, and the height above the
object there), the step of the first grasp, and the object's start position; then per checkpoint the
share of episodes that grasped, the median closest approach, and whether the approach misses by more the
further the object starts from where it usually is (a policy that has not learnt to localise it).

    python benchmarks/bench_reach.py --task=insertion --episodes=8 \
        --policy_path <run>/checkpoints/004000/pretrained_model <run>/checkpoints/008000/pretrained_model
"""

from __future__ import annotations

import argparse
import time
from functools import partial
from pathlib import Path

import torch


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--policy_path", nargs="+", required=True, help="LeRobot policy directories")
    parser.add_argument("--task", default="insertion")
    parser.add_argument("--episodes", type=int, default=8, help="episodes per policy, goals alternating")
    parser.add_argument("--seed", type=int, default=200000, help="first env seed (evaluation uses 100000+)")
    parser.add_argument("--max_steps", type=int, default=80, help="steps allowed to reach and grasp")
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    parser.add_argument("--out", default=str(Path(__file__).parent / "results" / "reach.json"))
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    from lerobot_vital.envs.vital_sim_env import VitalSimEnv
    from lerobot_vital.experiment.diagnostics import (
        cell,
        load_policy_dir,
        print_markdown_table,
        reach_episode,
        run_episodes,
        summarise_reach,
        write_policy_results,
    )

    results, started = {}, time.perf_counter()
    for path in args.policy_path:
        policy, pre, post, size = load_policy_dir(path)
        env = VitalSimEnv(args.task, "random", size)
        episodes = run_episodes(
            env, policy, pre, post, partial(reach_episode, max_steps=args.max_steps), args.episodes, args.seed
        )
        results[path] = {"summary": summarise_reach(episodes), "episodes": episodes}

    print(f"\n{args.task}, {args.episodes} episodes per policy, seeds {args.seed}+, {args.max_steps} steps")
    header = [
        "policy",
        "grasped %",
        "median closest xy (cm)",
        "median height there (cm)",
        "median grasp step",
        "rank corr. start offset / closest",
    ]
    rows = []
    for path, r in results.items():
        s = r["summary"]
        rows.append(
            [
                path,
                f"{s['grasped_pct']:.0f}",
                f"{s['median_closest_xy_cm']:.1f}",
                f"{s['median_height_at_closest_cm']:.1f}",
                cell(s["median_grasp_step"], ".0f"),
                f"{s['rho_offset_closest']:+.2f}",
            ]
        )
    print_markdown_table(header, rows)
    write_policy_results(
        args, args.episodes, time.perf_counter() - started, results, max_steps=args.max_steps
    )


if __name__ == "__main__":
    main()
