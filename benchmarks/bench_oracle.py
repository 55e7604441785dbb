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
erased share of what contact success needs (wiping), how close a candidate still holding the peg came to
the commanded hole at the end of its lookahead (insertion: the median over episodes of the closest, and the
share of episodes in which one came within the alignment tolerance), how often the oracle's anchor is the
world model's choice, how much more real progress over the lookahead it makes, and how well the
verifier's scores of the real frames rank the candidates by their real progress (wiping: also split at
progress 0.3, the eraser held over the commanded marks).

    python benchmarks/bench_oracle.py --policy_path=checkpoints/vital_sim/wipe --episodes=20 \\
        --variants=imagined+edit,verifier+edit,progress+edit

``--save_candidates=PREFIX`` also keeps, for each variant that executes the candidates, every steering
step's candidates (their real and imagined final frames, their real progress and their branches) in
``PREFIX.<variant>.npz`` (:mod:`lerobot_vital.verifiers.candidates`): ``bench_verifier_ranking.py`` scores
any visual verifier on them, and the progress model can train on them.

Runs over disjoint seed ranges (``--seed``, ``--episodes``) can go to separate processes; ``--from_json``
merges their JSON files per variant, in seed order, and summarises them again without running anything.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch

from lerobot_vital.experiment.diagnostics import (
    ORACLE_SCORERS,
    add_common_arguments,
    append_episodes,
    cell,
    goal_hold_progress,
    load_oracle,
    load_seed_runs,
    oracle_episode,
    print_markdown_table,
    ranking_rows,
    summarise_oracle,
    write_json,
    write_results,
)
from lerobot_vital.verifiers.candidates import CandidateSetWriter


def parse_variant(text: str) -> tuple[str, bool]:
    """'progress+edit' -> ('progress', True); 'verifier' -> ('verifier', False)."""
    scorer, _, edit = text.partition("+")
    if scorer not in ORACLE_SCORERS or edit not in ("", "edit"):
        raise ValueError(
            f"--variants entry {text!r}: expected <scorer>[+edit], scorer one of {ORACLE_SCORERS}"
        )
    return scorer, bool(edit)


def merge_runs(paths: list[str]) -> tuple[dict, dict]:
    """Episodes and step records per variant from saved runs, in seed order; and the first run's header."""
    runs = load_seed_runs(paths)
    merged: dict[str, dict] = {}
    for run in runs:
        for variant, d in run["variants"].items():
            append_episodes(
                merged.setdefault(variant, {"episodes": [], "steps": []}), d["episodes"], d["steps"]
            )
    return merged, runs[0]


def print_tables(task: str, results: dict) -> None:
    print(f"\n{task}: anchors picked by the world model or by the simulator")
    header = ["variant", "episodes", "overall %", "visual %", "contact %", "final progress", "erased"]
    header += ["same anchor %", "anchor's extra progress"]
    # insertion: how close to the commanded hole the best held candidate came (the clearance is 0.5 mm)
    offsets = any("closest_held_offset" in r["summary"] for r in results.values())
    if offsets:
        header += ["held candidate's closest to the hole (median mm)", "one within the tolerance %"]
    rows = []
    for variant, r in results.items():
        s = r["summary"]
        rates = [
            f"{s[k]:.0f} ± {s[k + '_se']:.0f}" for k in ("is_success", "visual_success", "contact_success")
        ]
        rows.append(
            [variant, s["n"], *rates, cell(s["progress"], ".3f"), cell(s["erased"], ".3f")]
            + [cell(s.get("same_anchor"), ".0f"), cell(s.get("anchor_gain"), "+.3f")]
        )
        if offsets:
            mm = s.get("closest_held_offset")
            rows[-1] += [
                cell(None if mm is None else 1000 * mm, ".1f"),
                cell(s.get("aligned_candidate"), ".0f"),
            ]
    print_markdown_table(header, rows)
    print("\nthe verifier on the real final frames: does it rank the candidates by their real progress?")
    header = [
        "variant, steps",
        "n",
        "candidates' progress spread",
        "rank correlation",
        "its pick's shortfall",
    ]
    rows = [
        [f"{variant}, {name}", *cells]
        for variant, r in results.items()
        if "ranked_steps" in r["summary"]
        for name, *cells in ranking_rows(r["summary"])
    ]
    print_markdown_table(header, rows)


def from_json(args) -> None:
    merged, head = merge_runs(args.from_json)
    split = goal_hold_progress(head["task"])
    results = {
        v: {**d, "summary": summarise_oracle(d["episodes"], d["steps"], split)} for v, d in merged.items()
    }
    print_tables(head["task"], results)
    count = max(len(d["episodes"]) for d in merged.values())
    head.update(
        seeds=[head["seeds"][0], head["seeds"][0] + count - 1],
        merged_from=args.from_json,
        summary={v: r["summary"] for v, r in results.items()},
        variants={v: {"episodes": r["episodes"], "steps": r["steps"]} for v, r in results.items()},
    )
    write_json(args.out, head)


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
    parser.add_argument(
        "--save_candidates",
        default=None,
        metavar="PREFIX",
        help="keep the executed candidates of each oracle variant in PREFIX.<variant>.npz",
    )
    parser.add_argument(
        "--from_json", nargs="+", default=None, help="merge and summarise saved runs instead of running"
    )
    args = parser.parse_args()
    if args.from_json:
        return from_json(args)
    variants = {v.strip(): parse_variant(v.strip()) for v in args.variants.split(",") if v.strip()}
    torch.set_num_threads(args.threads)

    from lerobot_vital.envs.tasks import GOALS

    policy, pre, post, env, branch_env = load_oracle(args)
    results, start_time = {}, time.perf_counter()
    for variant, (scorer, edit) in variants.items():
        episodes, records = [], []
        writer = CandidateSetWriter() if args.save_candidates and scorer != "imagined" else None
        for e in range(args.episodes):
            seed, goal = args.seed + e, GOALS[args.task][e % 2]
            episode, steps = oracle_episode(
                env, branch_env, policy, pre, post, seed, goal, scorer, edit, candidate_sets=writer
            )
            episodes.append(episode)
            records += [{"episode": e, **r} for r in steps]
            print(
                f"{variant} episode {e} seed {seed} {goal}: success {episode['is_success']}, visual "
                f"{episode['visual_success']}, progress {episode['progress']:.2f}, erased "
                f"{episode['erased']:.2f}, {episode['steps']} steps, {time.perf_counter() - start_time:.0f} s"
            )
        if writer is not None:
            path = writer.build().save(f"{args.save_candidates}.{variant}.npz")
            print(f"wrote {len(writer)} candidate sets to {path}")
        summary = summarise_oracle(episodes, records, goal_hold_progress(args.task))
        results[variant] = {"summary": summary, "episodes": episodes, "steps": records}
    print_tables(args.task, results)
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
