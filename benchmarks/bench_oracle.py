"""How far can visual mode selection take this base policy? Whole episodes with the world model replaced by
the simulator.

Runs a steered policy's candidates in the simulated benchmark. At every steering step the N candidates are
sampled as usual; each variant then picks the anchor with one scorer
(:class:`~lerobot_vital.experiment.diagnostics.OracleSteerer`):

* ``imagined``: the steered policy's own choice, the verifier's score of the world model's imagined final
  frame (the reference: ``imagined+edit`` is ViTaL, ``imagined`` visual lookahead);
* ``verifier``: the same verifier on the *real* final frame of every candidate, executed over the
  lookahead from the same state (its chunk, then a chunk the base policy samples on the real observations
  it led to: what the world model imagines), i.e. a perfect world model;
* ``progress``: the simulator's goal progress at the end of that lookahead (ties broken by the real
  verifier score), i.e. a perfect world model and verifier.

``+edit`` then applies ViTaL's tactile edit to the anchor (the policy's K and lambda). The state is rebuilt
for each candidate by a seeded reset and a replay of the executed prefix (the env is deterministic). The
episodes run to their end; reported per variant: overall / visual / contact success, final progress, the
erased share of what contact success needs (wiping), how often the oracle's anchor is the world model's
choice, and how much more real progress over the lookahead it makes.

    python benchmarks/bench_oracle.py --policy_path=checkpoints/vital_sim/wipe --episodes=20 \\
        --variants=imagined+edit,verifier+edit,progress+edit
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch

from lerobot_vital.experiment.diagnostics import (
    ORACLE_SCORERS,
    RecordingEnv,
    add_common_arguments,
    cell,
    component_overrides,
    load_steered,
    oracle_episode,
    policy_image_size,
    print_markdown_table,
    summarise_oracle,
    write_results,
)


def parse_variant(text: str) -> tuple[str, bool]:
    """'progress+edit' -> ('progress', True); 'verifier' -> ('verifier', False)."""
    scorer, _, edit = text.partition("+")
    if scorer not in ORACLE_SCORERS or edit not in ("", "edit"):
        raise ValueError(
            f"--variants entry {text!r}: expected <scorer>[+edit], scorer one of {ORACLE_SCORERS}"
        )
    return scorer, bool(edit)


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    add_common_arguments(parser, str(Path(__file__).parent / "results" / "oracle_wipe.json"), episodes=20)
    parser.add_argument(
        "--variants",
        default="imagined+edit,verifier+edit,progress+edit",
        help="comma-separated <scorer>[+edit], scorer one of " + ", ".join(ORACLE_SCORERS),
    )
    args = parser.parse_args()
    variants = {v.strip(): parse_variant(v.strip()) for v in args.variants.split(",") if v.strip()}
    torch.set_num_threads(args.threads)

    from lerobot_vital.envs.tasks import GOALS
    from lerobot_vital.envs.vital_sim_env import VitalSimEnv

    overrides = component_overrides(args.world_model, args.visual_verifier, args.tactile_verifier)
    policy, pre, post = load_steered(args.policy_path, "visual_lookahead", **overrides)
    size = policy_image_size(policy)
    env = RecordingEnv(VitalSimEnv(args.task, "random", size))
    branch_env = VitalSimEnv(args.task, "random", size)
    results, start_time = {}, time.perf_counter()
    for variant, (scorer, edit) in variants.items():
        episodes, records = [], []
        for e in range(args.episodes):
            seed, goal = args.seed + e, GOALS[args.task][e % 2]
            episode, steps = oracle_episode(env, branch_env, policy, pre, post, seed, goal, scorer, edit)
            episodes.append(episode)
            records += [{"episode": e, **r} for r in steps]
            print(
                f"{variant} episode {e} seed {seed} {goal}: success {episode['is_success']}, visual "
                f"{episode['visual_success']}, progress {episode['progress']:.2f}, erased "
                f"{episode['erased']:.2f}, {episode['steps']} steps, {time.perf_counter() - start_time:.0f} s"
            )
        results[variant] = {
            "summary": summarise_oracle(episodes, records),
            "episodes": episodes,
            "steps": records,
        }

    print(f"\n{args.task}: anchors picked by the world model or by the simulator ({args.episodes} episodes)")
    header = [
        "variant",
        "overall %",
        "visual %",
        "contact %",
        "final progress",
        "erased",
        "same anchor %",
        "anchor's extra progress",
    ]
    rows = []
    for variant, r in results.items():
        s = r["summary"]
        rows.append(
            [variant]
            + [
                f"{s[k]:.0f} ± {s[k + '_se']:.0f}"
                for k in ("is_success", "visual_success", "contact_success")
            ]
            + [
                cell(s["progress"], ".3f"),
                cell(s["erased"], ".3f"),
                cell(s.get("same_anchor"), ".0f"),
                cell(s.get("anchor_gain"), "+.3f"),
            ]
        )
    print_markdown_table(header, rows)
    write_results(
        args,
        time.perf_counter() - start_time,
        [],
        {v: r["summary"] for v, r in results.items()},
        [],
        variants={v: {"episodes": r["episodes"], "steps": r["steps"]} for v, r in results.items()},
        num_candidates=policy.steerer.num_candidates,
    )


if __name__ == "__main__":
    main()
