"""What the tactile edit does on the real simulator: a branch-and-compare of ViTaL's editing stage.

Runs a steered policy (mode ``vital``) in the simulated benchmark. At every steering step the visual
anchor and several edits of it (K re-run DDIM steps, guidance scale lambda; K:0 is plain re-noise and
denoise, without the tactile gradient) are each executed for one chunk from the same simulator state,
which is rebuilt by resetting the env with the episode's seed and replaying the executed prefix (the env
is deterministic). The real contact of each chunk is measured (of its first ``execute_steps`` actions, those
that run, where the policy executes fewer than a chunk); the episode itself continues with the
policy's own chunk. Variants share their re-noising noise, so differences are paired.

Per chunk: mean eraser-board force (wiping) or gel force (other tasks), the fraction of steps in the
task's target contact state (wiping: firm), the change of the commanded goal's progress, whether the
object is still held at the end, and how far the edit moved the executed actions (normalised units; dgrip:
the mean change of the gripper command, + closing harder). Also per tactile objective of the phase plan and
per contact state at the steering step (wiping: does the edit press harder where it is already excessive?).

    python benchmarks/bench_editing.py --policy_path=checkpoints/vital_sim/wipe --episodes=6 \\
        --variants=anchor,4:0,4:10,2:10,8:10

Runs over disjoint seed ranges can go to separate processes; ``--from_json`` merges their JSONs.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch

from lerobot_vital.envs.branching import TARGET_CONTACT_STATE, main_contact_force, run_branch
from lerobot_vital.experiment.diagnostics import (
    add_common_arguments,
    append_episodes,
    component_overrides,
    load_seed_runs,
    load_steered,
    mean_se,
    policy_image_size,
    run_steered_episode,
    to_raw_actions,
    write_json,
    write_results,
)

METRICS = ("force", "target_frac", "d_progress", "held", "dz", "dxy", "dgrip")


def parse_variant(text: str) -> tuple[int, float] | None:
    """'anchor' -> None; 'K:lambda' -> (K, lambda)."""
    if text == "anchor":
        return None
    try:
        k, lam = text.split(":")
        return int(k), float(lam)
    except ValueError as err:
        raise ValueError(f"--variants entry {text!r}: expected 'anchor' or 'K:lambda' (e.g. 4:10)") from err


def summarise(rows: list[dict], variants: list[str]) -> dict:
    """Mean +- s.e. per variant and metric, and paired differences against the anchor: over all steering
    steps, those that start in contact, and those under each tactile objective of the phase plan."""
    summary = {}
    subsets = [("all", lambda r: True), ("in_contact", lambda r: r["contact_at_start"])]
    for state in dict.fromkeys(r["state_at_start"] for r in rows):
        subsets.append((f"state at start: {state}", lambda r, state=state: r["state_at_start"] == state))
    for text in dict.fromkeys(r["tactile_text"] for r in rows):
        subsets.append((f"tactile: {text}", lambda r, text=text: r["tactile_text"] == text))
    for subset, keep in subsets:
        sel = [r for r in rows if keep(r)]
        summary[subset] = {"n": len(sel)}
        for name in variants:
            entry = {}
            for m in METRICS:
                entry[m], entry[m + "_se"] = mean_se(r["variants"][name][m] for r in sel)
                if name != "anchor" and "anchor" in variants:
                    d = [r["variants"][name][m] - r["variants"]["anchor"][m] for r in sel]
                    entry[m + "_minus_anchor"], entry[m + "_minus_anchor_se"] = mean_se(d)
            summary[subset][name] = entry
    return summary


def print_table(summary: dict, variants: list[str], task: str, target: str) -> None:
    print(f"\n{task}: real contact of one chunk per steering step (mean +- s.e.; paired diff vs anchor)")
    for subset in summary:
        print(f"\n[{subset}: {summary[subset]['n']} steering steps]")
        print(
            f"{'variant':>8} | {'force N':>14} | {target + ' frac':>14} | {'d progress %':>14} | {'held':>5} | "
            f"{'dz':>7} | {'|dxy|':>6} | {'dgrip':>7} | {'force - anchor':>15} | {'d prog - anchor':>15}"
        )
        for name in variants:
            s = summary[subset][name]
            paired = "force_minus_anchor" in s
            fd = f"{s['force_minus_anchor']:+.2f} +- {s['force_minus_anchor_se']:.2f}" if paired else ""
            pd = (
                f"{100 * s['d_progress_minus_anchor']:+.2f} +- {100 * s['d_progress_minus_anchor_se']:.2f}"
                if paired
                else ""
            )
            print(
                f"{name:>8} | {s['force']:6.2f} +- {s['force_se']:4.2f} | {s['target_frac']:6.2f} +- "
                f"{s['target_frac_se']:4.2f} | {100 * s['d_progress']:6.2f} +- {100 * s['d_progress_se']:4.2f} | "
                f"{s['held']:5.2f} | {s['dz']:+7.3f} | {s['dxy']:6.3f} | {s['dgrip']:+7.3f} | {fd:>15} | {pd:>15}"
            )


def from_json(args) -> None:
    """Merge saved runs over disjoint seed ranges (same variants) and summarise them as one."""
    runs = load_seed_runs(args.from_json)
    head, merged = runs[0], {"episodes": [], "steps": []}
    for run in runs:
        if run["variants"] != head["variants"]:
            raise ValueError(f"--from_json: variants {run['variants']} differ from {head['variants']}")
        append_episodes(merged, run["episodes"], run["steps"])
    episodes, rows = merged["episodes"], merged["steps"]
    summary = summarise(rows, head["variants"])
    print_table(summary, head["variants"], head["task"], TARGET_CONTACT_STATE[head["task"]])
    head.update(
        seeds=[head["seeds"][0], head["seeds"][0] + len(episodes) - 1],
        seconds=sum(r["seconds"] for r in runs),
        merged_from=args.from_json,
        episodes=episodes,
        summary=summary,
        steps=rows,
    )
    write_json(args.out, head)


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    add_common_arguments(parser, str(Path(__file__).parent / "results" / "editing_wipe.json"), episodes=6)
    parser.add_argument("--variants", default="anchor,4:0,4:10,2:10,8:10")
    parser.add_argument(
        "--from_json", nargs="+", default=None, help="merge and summarise saved runs instead of running"
    )
    args = parser.parse_args()
    if args.from_json:
        return from_json(args)
    torch.set_num_threads(args.threads)
    variants = [v.strip() for v in args.variants.split(",") if v.strip()]
    parsed = {v: parse_variant(v) for v in variants}

    from lerobot_vital.envs.tasks import GOALS, ContactState
    from lerobot_vital.envs.vital_sim_env import VitalSimEnv

    overrides = component_overrides(args)
    policy, pre, post = load_steered(args.policy_path, "vital", **overrides)
    size = policy_image_size(policy)
    env, branch_env = VitalSimEnv(args.task, "random", size), VitalSimEnv(args.task, "random", size)
    target = TARGET_CONTACT_STATE[args.task]
    sampler, steerer, runs = policy.sampler, policy.steerer, policy.execute_steps
    rows, episodes, start_time = [], [], time.perf_counter()
    for e in range(args.episodes):
        seed, goal = args.seed + e, GOALS[args.task][e % 2]

        def on_steer(prefix, last, info, e=e, seed=seed, goal=goal):
            result = last["result"]
            anchor_exec = sampler.executed(result.anchor)[:, :runs]
            gen = torch.Generator()
            row = {
                "episode": e,
                "step": len(prefix),
                "contact_at_start": main_contact_force(env) > 1.0,
                "state_at_start": ContactState(info["contact_state"]).name.lower(),
                "tactile_text": last["phases"][0].tactile,
                "variants": {},
            }
            for name, spec in parsed.items():
                if spec is None:
                    chunk = anchor_exec
                else:
                    gen.manual_seed(seed * 1000 + len(prefix))  # the same noise for every variant
                    edited, _ = steerer.edit(
                        result.anchor,
                        last["history"],
                        last["raw_observation"],
                        [p.tactile for p in last["phases"]],
                        gen,
                        *spec,
                    )
                    chunk = sampler.executed(edited)[:, :runs]
                measured = run_branch(branch_env, seed, goal, prefix, to_raw_actions(post, chunk)).summary(
                    target
                )
                diff = (chunk - anchor_exec)[0]
                measured["dz"] = float(diff[:, 2].mean())
                measured["dxy"] = float(diff[:, :2].norm(dim=-1).mean())
                measured["dgrip"] = float(diff[:, 6].mean())  # + closes the gripper harder
                row["variants"][name] = measured
            rows.append(row)

        prefix, info = run_steered_episode(env, policy, pre, post, seed, goal, on_steer)
        episodes.append({"seed": seed, "goal": goal, "progress": info["progress"], "steps": len(prefix)})
        print(
            f"episode {e} seed {seed} {goal}: final progress {info['progress']:.2f}, "
            f"{len(rows)} steering steps so far, {time.perf_counter() - start_time:.0f} s"
        )

    summary = summarise(rows, variants)
    print_table(summary, variants, args.task, target)
    configured = {"edit_steps": policy.config.edit_steps, "guidance_scale": policy.config.guidance_scale}
    write_results(
        args,
        time.perf_counter() - start_time,
        episodes,
        summary,
        rows,
        variants=variants,
        configured=configured,
    )


if __name__ == "__main__":
    main()
