"""Do visual verifiers order a steering step's candidates by their real progress? Offline, on saved candidates.

Reads candidate sets (``bench_oracle.py --save_candidates``: per steering step, every candidate's real
final frame of each camera after the lookahead, the world model's imagined one, and its real goal progress)
and scores them - real frames (a perfect world model) and imagined frames (what ViTaL scores) - with each
visual verifier given, on the camera it was trained on (``path@camera`` picks another; ``a+b`` averages
the scores of several verifiers, e.g. a front-camera and a wrist-camera one). No simulation: seconds per
verifier, so verifiers can be compared on the same thousands of candidates before a whole-episode run.

Reported per verifier, over all steps and split at the task's stage progress (wiping: 0.3, eraser held
over the commanded marks): the rank correlation of scores with real progress, how much less progress
the verifier's pick makes than the best candidate, and what a random pick loses. Then, per camera, how
well the imagined frames separate the candidates: the siblings' distance from each other, real and
imagined, the imagined frames' error, and how the two distance patterns correlate.

``--world_models`` (sets recorded with their branches) imagines the same candidates again with each world
model given, from the stored observation and each candidate's executed actions (``reimagine``): the world
model alone, without the policy's second chunk sampled on an imagined frame, and any world model on the
same candidates. ``--lookahead_policy`` imagines them again as that steered policy does, from each
candidate's executed chunk and the policy's later chunks on the imagined frames (``lookahead_again``), so
its lookahead options (``--lookahead_draws``: a candidate scored by the mean over several draws of its
later chunks; ``--lookahead_noise``) are compared on the same candidates. ``--latent_heads`` (progress
verifiers on the world model's imagined latents, ``lerobot-vital-train-latent-verifier``) rank the same
candidates imagined once as ``--lookahead_policy`` imagines them (one draw, seed ``--seed``; the latents kept
in ``--latent_cache``).

    python benchmarks/bench_verifier_ranking.py \\
        --candidates=benchmarks/results/diagnostics/candidates_wipe.verifier+edit.npz \\
        --verifiers checkpoints/vital_sim/wipe/visual_verifier outputs/wrist+outputs/front
    python benchmarks/bench_verifier_ranking.py --candidates outputs/candidates/steered/*.npz \
        --lookahead_policy=checkpoints/vital_sim/wipe --latent_heads outputs/latent_verifier/verifier --seed=1
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from lerobot_vital.experiment.diagnostics import (
    goal_hold_progress,
    imagination_fidelity,
    load_steered,
    lookahead_again,
    print_markdown_table,
    ranking_rows,
    reimagine,
    staged_ranking,
    write_json,
)
from lerobot_vital.scripts.train_latent_verifier import held_out_ranking
from lerobot_vital.verifiers import load_visual_verifier, load_visual_verifier_on_camera
from lerobot_vital.verifiers.candidates import (
    CandidateSets,
    candidate_files,
    rank_candidates,
    score_candidates,
)
from lerobot_vital.world_model import load_world_model


def load_spec(spec: str) -> list[tuple]:
    """(verifier, camera) of each ``path[@camera]`` of ``spec`` (joined by ``+``); the camera defaults to the
    one the verifier was trained on."""
    return [load_visual_verifier_on_camera(item) for item in spec.split("+")]


def spec_scores(parts: list[tuple], sets: CandidateSets, source: str) -> np.ndarray:
    """(S, N) scores of the ``source`` frames, averaged over the spec's verifiers."""
    return np.mean([score_candidates(sets, v.score, camera, source) for v, camera in parts], axis=0)


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--candidates", nargs="+", required=True, help="candidate-set .npz files")
    parser.add_argument("--verifiers", nargs="*", default=[], help="path[@camera][+path[@camera]...]")
    parser.add_argument(
        "--latent_heads", nargs="*", default=[], help="latent progress verifiers (need --lookahead_policy)"
    )
    parser.add_argument(
        "--latent_cache", default=None, help="where the latents the heads read are kept (default: a temp dir)"
    )
    parser.add_argument(
        "--world_models", nargs="*", default=[], help="world models that imagine the candidates again"
    )
    parser.add_argument(
        "--lookahead_policy",
        default=None,
        help="a vital_steered policy that imagines the candidates again as it steers, from their executed "
        "chunks (its --lookahead_draws, --lookahead_noise; the first draw's frames give the fidelity table)",
    )
    parser.add_argument("--lookahead_draws", type=int, default=None, help="override the policy's")
    parser.add_argument(
        "--lookahead_noise", default=None, help="override the policy's (independent | shared)"
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of the looked-ahead draws")
    parser.add_argument("--task", default="wipe", help="sets the stage split")
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    parser.add_argument(
        "--out", default=str(Path(__file__).parent / "results" / "diagnostics" / "verifier_ranking_wipe.json")
    )
    args = parser.parse_args()
    if not args.verifiers and not args.latent_heads:
        parser.error("give --verifiers or --latent_heads")
    if args.latent_heads and not args.lookahead_policy:
        parser.error("--latent_heads: the heads read latents imagined by a policy; give --lookahead_policy")
    torch.set_num_threads(args.threads)
    sets = CandidateSets.load(args.candidates)
    split = goal_hold_progress(args.task)
    # frame source -> (the sets whose ``source`` frames are scored, averaged over the list, that source)
    views = {s: ([sets], s) for s, frames in sets.sources().items() if frames}
    for path in args.world_models:
        start = time.perf_counter()
        imagined = reimagine(sets, load_world_model(path))
        print(
            f"{path} imagined {len(sets)} x {sets.progress.shape[1]} candidates in "
            f"{time.perf_counter() - start:.0f} s"
        )
        views[f"re-imagined by {path}"] = ([dataclasses.replace(sets, imagined=imagined)], "imagined")
    if args.lookahead_policy and args.verifiers:
        start = time.perf_counter()
        given = {"lookahead_draws": args.lookahead_draws, "lookahead_noise": args.lookahead_noise}
        policy, _, _ = load_steered(
            args.lookahead_policy, "visual_lookahead", **{k: v for k, v in given.items() if v}
        )
        draws = lookahead_again(sets, policy, torch.Generator().manual_seed(args.seed))
        steerer = policy.steerer
        m = next(iter(draws.values())).shape[2]
        name = f"looked ahead again ({steerer.lookahead_noise} noise, {m} draws)"
        print(
            f"{name}: {len(sets)} x {sets.progress.shape[1]} candidates in {time.perf_counter() - start:.0f} s"
        )
        views[name] = (
            [dataclasses.replace(sets, imagined={k: v[:, :, i] for k, v in draws.items()}) for i in range(m)],
            "imagined",
        )
    results: dict[str, dict] = {}
    for spec in args.verifiers:
        parts = load_spec(spec)
        for name, (draws, source) in views.items():
            start = time.perf_counter()
            scores = np.mean([spec_scores(parts, view, source) for view in draws], axis=0)
            results.setdefault(spec, {})[name] = {
                "cameras": [camera for _, camera in parts],
                "seconds": time.perf_counter() - start,
                **staged_ranking(rank_candidates(scores, sets.progress), split),
            }
    if args.latent_heads:
        latent_policy, _, _ = load_steered(
            args.lookahead_policy,
            "visual_lookahead",
            lookahead_draws=1,
            **({"lookahead_noise": args.lookahead_noise} if args.lookahead_noise else {}),
        )
        with tempfile.TemporaryDirectory() as tmp:
            cache = Path(args.latent_cache or tmp)
            for path in args.latent_heads:
                head = load_visual_verifier(path)
                if not hasattr(head, "latent_keys"):
                    parser.error(
                        f"--latent_heads {path}: not a latent progress verifier ({type(head).__name__})"
                    )
                start = time.perf_counter()
                r = held_out_ranking(
                    head,
                    candidate_files(args.candidates),
                    latent_policy,
                    args.lookahead_policy,
                    cache,
                    args.seed,
                    args.task,
                )
                results[path] = {
                    "imagined latents": {
                        "seconds": time.perf_counter() - start,
                        "cameras": head.latent_keys,
                        **r,
                    }
                }
    header = [
        "verifier",
        "frames",
        "steps",
        "n",
        "progress spread",
        "rank correlation",
        "its pick's shortfall",
    ]
    header.append("random pick's shortfall")
    rows = [
        [spec, source, *row]
        for spec, by_source in results.items()
        for source, r in by_source.items()
        for row in ranking_rows(r, random_pick=True)
    ]
    print(f"\n{len(sets)} steering steps x {sets.progress.shape[1]} candidates from {args.candidates}")
    print_markdown_table(header, rows)
    fidelity = {
        f"{cam}, {name}": imagination_fidelity(draws[0], cam)
        for name, (draws, source) in views.items()
        if source == "imagined"
        for cam in draws[0].cameras
        if cam in draws[0].imagined
    }
    if fidelity:
        print("\nthe imagined final frames against the real ones (mean absolute pixel difference, [0, 1])")
        print_markdown_table(
            [
                "camera, frames",
                "real siblings apart",
                "imagined siblings apart",
                "imagined vs real",
                "distance corr.",
            ],
            [
                [cam]
                + [
                    f"{f[k]:.4f} ± {f[k + '_se']:.4f}"
                    for k in ("real_sibling_distance", "imagined_sibling_distance", "imagined_error")
                ]
                + [f"{f['distance_corr']:+.2f} ± {f['distance_corr_se']:.2f}"]
                for cam, f in fidelity.items()
            ],
        )
    write_json(
        args.out,
        {
            "candidates": args.candidates,
            "task": args.task,
            "num_steps": len(sets),
            "num_candidates": int(sets.progress.shape[1]),
            "seeds": sorted({int(s) for s in sets.seeds}),
            "world_models": args.world_models,
            "lookahead_policy": args.lookahead_policy,
            "lookahead_draws": args.lookahead_draws,
            "lookahead_noise": args.lookahead_noise,
            "latent_heads": args.latent_heads,
            "seed": args.seed,
            "verifiers": results,
            "imagination_fidelity": fidelity,
        },
    )


if __name__ == "__main__":
    main()
