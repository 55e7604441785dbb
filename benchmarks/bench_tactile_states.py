"""Does a tactile verifier order the contact states the way its phrase asks? On a recorded dataset.

Encodes each episode of a LeRobotDataset (``label.contact_state`` per frame) with the world model, takes
its ground-truth tactile latents (GT) and the world model's one-block predictions of them (Pred, what the
tactile edit differentiates), and scores both with each tactile verifier given, for each phrase. Per
verifier, source and phrase: the mean reward of each contact state, and the pairwise order accuracy over
frames of states the phrase ranks differently (``PHRASE_RELEVANCE``: a pair counts when the frame of the
more relevant state scores higher; pairs sampled, ties wrong), overall and for each two states
("firm>excessive"). The world model's encoding, the slow part, is shared by all the verifiers.

    python benchmarks/bench_tactile_states.py --dataset_root=<dataset> \\
        --tactile_verifiers checkpoints/vital_sim/wipe/tactile_verifier <other head> \\
        --episodes 3 17 42 --out benchmarks/results/diagnostics/tactile_states_wipe.json
"""

from __future__ import annotations

import argparse
import time

import torch

from lerobot_vital.experiment.diagnostics import cell, print_markdown_table, write_json
from lerobot_vital.verifiers.contact_states import PHRASE_RELEVANCE

SOURCES = ("gt", "pred")


def order_accuracy(
    rewards: torch.Tensor, states: torch.Tensor, relevance: dict[int, float], pairs: int, seed: int
) -> tuple[float | None, int]:
    """Share of sampled frame pairs of differently-relevant states whose rewards follow the relevance."""
    keep = torch.tensor([int(s) in relevance for s in states], dtype=torch.bool)
    rewards, states = rewards[keep], states[keep]
    if len(states) < 2:
        return None, 0
    rel = torch.tensor([relevance[int(s)] for s in states])
    gen = torch.Generator().manual_seed(seed)
    a, b = torch.randint(len(states), (2, pairs), generator=gen)
    differ = rel[a] != rel[b]
    a, b = a[differ], b[differ]
    if len(a) == 0:
        return None, 0
    sign = torch.sign(rel[a] - rel[b])
    correct = torch.sign(rewards[a] - rewards[b]) == sign
    return float(correct.float().mean()), int(len(a))


def state_pair_accuracy(
    rewards: torch.Tensor,
    states: torch.Tensor,
    relevance: dict[int, float],
    names: list[str],
    pairs: int,
    seed: int,
) -> dict[str, float]:
    """For each two states present that the phrase ranks differently ("firm>excessive"): the share of
    sampled (frame of the more relevant, frame of the other) pairs whose rewards are in that order."""
    gen = torch.Generator().manual_seed(seed)
    present = [s for s in sorted(relevance, key=lambda s: -relevance[s]) if (states == s).any()]
    out = {}
    for i, hi in enumerate(present):
        for lo in present[i + 1 :]:
            if relevance[hi] == relevance[lo]:
                continue
            r_hi, r_lo = rewards[states == hi], rewards[states == lo]
            a = torch.randint(len(r_hi), (pairs,), generator=gen)
            b = torch.randint(len(r_lo), (pairs,), generator=gen)
            out[f"{names[hi]}>{names[lo]}"] = float((r_hi[a] > r_lo[b]).float().mean())
    return out


def main() -> None:
    from lerobot_vital.scripts.train_verifiers import tactile_latents
    from lerobot_vital.verifiers import load_tactile_verifier
    from lerobot_vital.verifiers.data import load_episodes
    from lerobot_vital.world_model import load_world_model

    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--dataset_root", required=True, help="LeRobotDataset with label.contact_state")
    parser.add_argument("--world_model", default="checkpoints/vital_sim/wipe/world_model")
    parser.add_argument(
        "--tactile_verifiers", nargs="+", default=["checkpoints/vital_sim/wipe/tactile_verifier"]
    )
    parser.add_argument("--phrases", nargs="+", default=["wipe the board"])
    parser.add_argument(
        "--episodes", nargs="*", type=int, default=None, help="episode indices (default: all)"
    )
    parser.add_argument("--pairs", type=int, default=20000, help="frame pairs sampled per order accuracy")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    parser.add_argument("--out", default="benchmarks/results/diagnostics/tactile_states.json")
    args = parser.parse_args()
    for phrase in args.phrases:
        if phrase not in PHRASE_RELEVANCE:
            parser.error(
                f"--phrases: {phrase!r} has no entry in PHRASE_RELEVANCE; known: {list(PHRASE_RELEVANCE)}"
            )
    torch.set_num_threads(args.threads)
    start = time.time()

    world_model = load_world_model(args.world_model, map_location="cpu").eval()
    verifiers = {path: load_tactile_verifier(path).eval() for path in args.tactile_verifiers}
    episodes = load_episodes(args.dataset_root, episodes=args.episodes, show_progress=False)
    latents = {s: [] for s in SOURCES}
    states = {s: [] for s in SOURCES}
    with torch.inference_mode():
        for ep in episodes:
            if ep.contact_state is None:
                raise KeyError(
                    f"{args.dataset_root}: episode {ep.index} has no 'label.contact_state' feature"
                )
            entry, _ = tactile_latents(world_model, ep, 1, True)
            latents["gt"].append(entry.gt.float())
            states["gt"].append(ep.contact_state)
            if entry.predicted is not None:
                latents["pred"].append(entry.predicted.float())
                states["pred"].append(ep.contact_state[entry.times])
        latents = {s: torch.cat(v) for s, v in latents.items()}
        states = {s: torch.cat(v) for s, v in states.items()}

        results, rows = {}, []
        for path, verifier in verifiers.items():
            names = list(verifier.config.contact_state_names)
            results[path] = {}
            for phrase in args.phrases:
                relevance = {names.index(n): r for n, r in PHRASE_RELEVANCE[phrase].items() if n in names}
                entry = {}
                for source in SOURCES:
                    lat, st = latents[source], states[source]
                    reward = torch.cat(
                        [verifier.reward(lat[i : i + 512], phrase) for i in range(0, len(lat), 512)]
                    )
                    per_state = {
                        names[s]: {"frames": int((st == s).sum()), "reward": float(reward[st == s].mean())}
                        for s in st.unique().tolist()
                    }
                    acc, n = order_accuracy(reward.cpu(), st.cpu(), relevance, args.pairs, args.seed)
                    by_pair = state_pair_accuracy(
                        reward.cpu(), st.cpu(), relevance, names, args.pairs, args.seed
                    )
                    entry[source] = {
                        "states": per_state,
                        "order_accuracy": acc,
                        "order_pairs": n,
                        "state_pair_accuracy": by_pair,
                    }
                    ranked = sorted(per_state, key=lambda k: -per_state[k]["reward"])
                    rows.append(
                        [
                            path,
                            phrase,
                            source,
                            cell(acc, ".3f"),
                            " > ".join(
                                f"{k} {per_state[k]['reward']:+.2f} ({per_state[k]['frames']})"
                                for k in ranked
                            ),
                            ", ".join(f"{k} {v:.2f}" for k, v in by_pair.items()),
                        ]
                    )
                results[path][phrase] = entry

    print(f"\n{len(episodes)} episodes of {args.dataset_root}; reward per contact state (frames), best first")
    print_markdown_table(
        ["tactile verifier", "phrase", "source", "order accuracy", "states", "pairs of states in order"], rows
    )
    write_json(
        args.out,
        {
            "dataset_root": args.dataset_root,
            "episodes": [ep.index for ep in episodes],
            "world_model": args.world_model,
            "seconds": time.time() - start,
            "relevance": {p: PHRASE_RELEVANCE[p] for p in args.phrases},
            "verifiers": results,
        },
    )


if __name__ == "__main__":
    main()
