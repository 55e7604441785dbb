"""How good is visual mode selection? Imagined against real outcomes of every candidate, on the simulator.

Runs a steered policy (default mode ``visual_lookahead``) in the simulated benchmark. At the first
steering steps of each episode, every one of the N candidates is executed for real from the same state
(the env is rebuilt by a seeded reset and a replay of the executed prefix): its first chunk, then a chunk
the base policy samples on the real observations it led to, i.e. what the world model imagined over
H = 2 chunks. The real final front frame is scored by the same visual verifier, and the real outcome is
read off the simulator (goal progress, object still held, first board side / hole / cup correct).

Reported per steering step and averaged: the rank correlation of imagined and real verifier scores and of
imagined scores and real progress; the chosen candidate's real outcome against the average candidate
(what selection gains) and against the candidate with the best real score (the oracle of this verifier).
Split by whether the object was already held at the step, since grasping and wiping fail differently.

    python benchmarks/bench_selection.py --policy_path=checkpoints/vital_sim/wipe --episodes=8
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch

from lerobot_vital.experiment.diagnostics import (
    add_common_arguments,
    component_overrides,
    load_steered,
    lookahead_outcome,
    mean_se,
    policy_image_size,
    run_steered_episode,
    spearman,
    write_results,
)

OUTCOMES = ("real_score", "progress", "held", "visual_ok")


def summarise(rows: list[dict]) -> dict:
    out = {}
    for subset, keep in (
        ("all", lambda r: True),
        ("not_held_at_step", lambda r: not r["held_at_step"]),
        ("held_at_step", lambda r: r["held_at_step"]),
    ):
        sel = [r for r in rows if keep(r)]
        entry = {"n": len(sel)}
        for key in ("rho_score", "rho_progress"):
            entry[key], entry[key + "_se"] = mean_se(r[key] for r in sel)
        for m in OUTCOMES:
            for who in ("chosen", "mean", "oracle"):
                entry[f"{who}_{m}"], entry[f"{who}_{m}_se"] = mean_se(r[who][m] for r in sel)
            gain = [r["chosen"][m] - r["mean"][m] for r in sel]
            entry[f"gain_{m}"], entry[f"gain_{m}_se"] = mean_se(gain)
        entry["imagined_chosen"], entry["imagined_chosen_se"] = mean_se(r["imagined_chosen"] for r in sel)
        # can the imagined scores rank the candidates of a step at all? the spread of their real scores
        # (the signal) against the spread of the imagined-minus-real error once each step's mean is removed
        # (the noise); the chosen candidate's imagined excess over its real score is mostly the max of noisy
        # estimates when the mean imagined score matches the mean real one
        imagined = [np.asarray(r["imagined"], np.float64) for r in sel]
        real = [np.asarray([o["real_score"] for o in r["outcomes"]], np.float64) for r in sel]
        entry["mean_imagined"], _ = mean_se(i.mean() for i in imagined)
        entry["within_step_real_std"], _ = mean_se(x.std() for x in real)
        entry["within_step_error_std"], _ = mean_se(
            ((i - i.mean()) - (x - x.mean())).std() for i, x in zip(imagined, real, strict=True)
        )
        out[subset] = entry
    return out


def print_table(summary: dict, task: str) -> None:
    print(f"\n{task}: visual selection, imagined vs real over H (mean +- s.e. over steering steps)")
    head = f"{'subset':>17} | {'n':>3} | {'rho(imag, real score)':>21} | {'rho(imag, progress)':>19}"
    for m in OUTCOMES:
        head += f" | {m + ' chosen/mean/oracle':>27}"
    print(head + f" | {'imagined chosen':>15} | {'imagined/real mean':>18} | {'real spread/error':>17}")
    for subset, s in summary.items():
        if not s["n"]:
            continue
        line = (
            f"{subset:>17} | {s['n']:>3} | {s['rho_score']:+9.2f} +- {s['rho_score_se']:5.2f}    "
            f"| {s['rho_progress']:+8.2f} +- {s['rho_progress_se']:5.2f}   "
        )
        for m in OUTCOMES:
            line += f" | {s['chosen_' + m]:7.2f} / {s['mean_' + m]:5.2f} / {s['oracle_' + m]:5.2f}    "
        line += (
            f" | {s['imagined_chosen']:15.2f} | {s['mean_imagined']:8.2f} / {s['mean_real_score']:5.2f}   "
        )
        print(line + f" | {s['within_step_real_std']:7.3f} / {s['within_step_error_std']:5.3f}")


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    add_common_arguments(parser, str(Path(__file__).parent / "results" / "selection_wipe.json"), episodes=8)
    parser.add_argument("--mode", default="visual_lookahead", help="steering mode that runs the episodes")
    parser.add_argument(
        "--steps_per_episode", type=int, default=6, help="steering steps measured per episode"
    )
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    from lerobot_vital.envs.tasks import GOALS
    from lerobot_vital.envs.vital_sim_env import VitalSimEnv

    overrides = component_overrides(args)
    policy, pre, post = load_steered(args.policy_path, args.mode, **overrides)
    if args.mode not in ("visual_lookahead", "naive_fusion", "vital"):
        raise ValueError(f"--mode={args.mode!r}: needs a mode with visual selection")
    size = policy_image_size(policy)
    env, branch_env = VitalSimEnv(args.task, "random", size), VitalSimEnv(args.task, "random", size)
    sampler = policy.sampler
    n = policy.steerer.num_candidates
    rows, episodes, start_time = [], [], time.perf_counter()

    for e in range(args.episodes):
        seed, goal = args.seed + e, GOALS[args.task][e % 2]
        measured = [0]

        def on_steer(prefix, last, _info, e=e, seed=seed, goal=goal, measured=measured):
            if measured[0] >= args.steps_per_episode:
                return
            measured[0] += 1
            result, text = last["result"], last["phases"][0].visual
            gen = torch.Generator().manual_seed(seed * 1000 + len(prefix))
            held = bool(env.task_logic.grasped)
            outcomes = []
            for i in range(n):
                chunk = sampler.executed(result.candidates[i : i + 1])
                outcomes.append(
                    lookahead_outcome(policy, pre, post, branch_env, seed, goal, prefix, chunk, text, gen)
                )
            imagined = result.visual_scores[0].tolist()
            real = [o["real_score"] for o in outcomes]
            chosen, oracle = result.chosen[0], int(np.argmax(real))
            rows.append(
                {
                    "episode": e,
                    "step": len(prefix),
                    "held_at_step": held,
                    "imagined": imagined,
                    "outcomes": outcomes,
                    "imagined_chosen": imagined[chosen],
                    "rho_score": spearman(imagined, real),
                    "rho_progress": spearman(imagined, [o["progress"] for o in outcomes]),
                    "chosen": outcomes[chosen],
                    "oracle": outcomes[oracle],
                    "mean": {m: float(np.mean([o[m] for o in outcomes])) for m in OUTCOMES},
                }
            )

        prefix, info = run_steered_episode(env, policy, pre, post, seed, goal, on_steer)
        episodes.append(
            {
                "seed": seed,
                "goal": goal,
                "progress": info["progress"],
                "visual_success": bool(info["visual_success"]),
                "steps": len(prefix),
            }
        )
        print(
            f"episode {e} seed {seed} {goal}: visual {info['visual_success']}, progress {info['progress']:.2f}, "
            f"{len(rows)} steps measured, {time.perf_counter() - start_time:.0f} s"
        )

    summary = summarise(rows)
    print_table(summary, args.task)
    write_results(
        args, time.perf_counter() - start_time, episodes, summary, rows, mode=args.mode, num_candidates=n
    )


if __name__ == "__main__":
    main()
