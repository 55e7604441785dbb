"""Preference-order accuracy of the verifiers (paper App. F) and reward traces (Fig. 5).

Each held-out rollout gets a score per modality, the mean reward over its length (Eq. 9), on ground-truth
observations (GT) and on world-model predictions (Pred). For every pair of rollouts of one task whose outcome
labels differ (``visual_success`` for the visual verifier, ``contact_success`` for the tactile one), the
pair counts as correct when the reward-induced order matches the label order (a tie counts as wrong).

The reward at each step uses the objective of the phase active at that step: phases follow the
instruction's phase plan, advancing when the visual reward passes the phase's ``visual_threshold`` or after
its ``hold_steps``, as at steering time.
"""

from __future__ import annotations

import itertools
import math
import random
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from torch import Tensor

from lerobot_vital.steering.interfaces import LatentWorldModel, TactileVerifier, VisualVerifier
from lerobot_vital.verifiers.data import Episode, encode_episode, predict_episode
from lerobot_vital.verifiers.task_texts import plan_for, rival_texts, task_family

SOURCES = ("gt", "pred")
MODALITIES = ("visual", "tactile")


@dataclass
class EpisodeTraces:
    """Per-step rewards of one rollout under one source (GT or Pred)."""

    episode: int
    task: str
    source: str
    times: Tensor  # (T',) frame index each reward refers to
    phase: Tensor  # (T',) active phase index
    visual: Tensor  # (T',) visual reward of the active phase's objective
    tactile: Tensor | None  # (T',) tactile reward of the active phase's objective
    visual_by_text: dict[str, Tensor] = field(default_factory=dict)
    tactile_by_text: dict[str, Tensor] = field(default_factory=dict)

    def mean(self, modality: str) -> float:
        trace = self.visual if modality == "visual" else self.tactile
        if trace is None or trace.numel() == 0:
            return float("nan")
        return float(trace.float().mean())


def follow_phases(plan: dict[str, Any], visual_by_text: dict[str, Tensor], length: int) -> Tensor:
    """Active phase index per step (T,), advancing on visual_threshold / hold_steps as the steerer does."""
    phases = plan["phases"]
    out = torch.zeros(length, dtype=torch.long)
    index, in_phase = 0, 0
    for t in range(length):
        out[t] = index
        in_phase += 1
        if index == len(phases) - 1:
            continue
        adv = phases[index].get("advance") or {"visual_threshold": 0.7}
        passed = (
            "visual_threshold" in adv
            and float(visual_by_text[phases[index]["visual"]][t]) > adv["visual_threshold"]
        )
        held = "hold_steps" in adv and in_phase >= int(adv["hold_steps"])
        if passed or held:
            index, in_phase = index + 1, 0
    return out


def _score_frames(verifier: VisualVerifier, frames: Tensor, text: str, batch_size: int) -> Tensor:
    return torch.cat(
        [
            verifier.score(frames[s : s + batch_size], text).float().cpu()
            for s in range(0, len(frames), batch_size)
        ]
    )


def _online_visual(
    verifier: VisualVerifier, frames: Tensor, plan: dict[str, Any]
) -> tuple[Tensor, Tensor, dict[str, Tensor]]:
    """Step-by-step scoring for backends with a context window (observe / reset at phase switches)."""
    phases = plan["phases"]
    verifier.reset()
    index, in_phase = 0, 0
    phase, scores = [], []
    for t in range(len(frames)):
        text = phases[index]["visual"]
        s = float(verifier.score(frames[t : t + 1], text)[0])
        verifier.observe(frames[t])
        phase.append(index)
        scores.append(s)
        in_phase += 1
        if index < len(phases) - 1:
            adv = phases[index].get("advance") or {"visual_threshold": 0.7}
            if ("visual_threshold" in adv and s > adv["visual_threshold"]) or (
                "hold_steps" in adv and in_phase >= int(adv["hold_steps"])
            ):
                index, in_phase = index + 1, 0
                if phases[index]["visual"] != text:
                    verifier.reset()
    score_t = torch.tensor(scores)
    return torch.tensor(phase), score_t, {}


def score_episode(
    episode: Episode,
    visual: VisualVerifier | None,
    tactile: TactileVerifier | None,
    world_model: LatentWorldModel | None,
    source: str,
    image_key: str,
    plans: dict[str, dict[str, Any]] | None = None,
    batch_size: int = 64,
    encoded: dict[str, Tensor] | None = None,
) -> EpisodeTraces:
    """Visual and tactile reward traces of one episode on GT observations or world-model predictions.

    ``encoded``: the episode's latents from :func:`encode_episode`, when the caller has them (scoring both
    sources of an episode encodes it once)."""
    if source not in SOURCES:
        raise ValueError(f"source must be one of {SOURCES}, got {source!r}")
    if world_model is None and (source == "pred" or tactile is not None):
        raise ValueError("a world model is needed for Pred and for tactile latents")
    plan = plan_for(episode.task, plans)
    if source == "gt":
        times = torch.arange(len(episode))
        frames = episode.frames[image_key]
        tactile_latent = None
        if tactile is not None:
            if encoded is None:
                encoded = encode_episode(world_model, episode, batch_size)
            tactile_latent = encoded[world_model.tactile_key]
    else:
        times, latents, images = predict_episode(
            world_model, episode, [image_key], batch_size, encoded=encoded
        )
        frames = images.get(image_key, torch.zeros(0, 3, 1, 1))
        tactile_latent = latents.get(world_model.tactile_key) if tactile is not None else None

    n = len(times)
    visual_texts = list(dict.fromkeys(p["visual"] for p in plan["phases"]))
    # rival goals are scored too (for the trace plot: the commanded goal against the other one)
    visual_texts += [r for t in list(visual_texts) for r in rival_texts(t) if r not in visual_texts]
    visual_by_text: dict[str, Tensor] = {}
    if visual is None:
        phase = torch.zeros(n, dtype=torch.long)
        visual_trace = torch.full((n,), float("nan"))
    elif getattr(visual, "uses_context", False):
        phase, visual_trace, visual_by_text = _online_visual(visual, frames, plan)
    else:
        with torch.no_grad():
            visual_by_text = {t: _score_frames(visual, frames, t, batch_size) for t in visual_texts}
        phase = follow_phases(plan, visual_by_text, n)
        visual_trace = _active_trace(plan, visual_by_text, phase, "visual")

    tactile_trace, tactile_by_text = None, {}
    if tactile is not None and tactile_latent is not None:
        phrases = list(dict.fromkeys(p["tactile"] for p in plan["phases"]))
        with torch.no_grad():
            for phrase in phrases:
                tactile_by_text[phrase] = torch.cat(
                    [
                        tactile.reward(tactile_latent[s : s + batch_size].to(_device(tactile)), phrase)
                        .float()
                        .cpu()
                        for s in range(0, n, batch_size)
                    ]
                )
        tactile_trace = _active_trace(plan, tactile_by_text, phase, "tactile")
    return EpisodeTraces(
        episode.index,
        episode.task,
        source,
        times,
        phase,
        visual_trace,
        tactile_trace,
        visual_by_text,
        tactile_by_text,
    )


def _active_trace(plan: dict[str, Any], by_text: dict[str, Tensor], phase: Tensor, modality: str) -> Tensor:
    """Per step, the reward of the active phase's ``modality`` objective."""
    if not len(phase):
        return torch.zeros(0)
    return torch.stack([by_text[plan["phases"][int(p)][modality]][i] for i, p in enumerate(phase)])


def retarget_visual(traces: EpisodeTraces, instruction: str, plan: dict[str, Any]) -> EpisodeTraces | None:
    """The visual trace of the same frames under another instruction's plan, from the texts already scored.

    Returns None when a phase objective of ``plan`` was not scored (or the verifier keeps a context, whose
    scores depend on the phases followed); the episode must then be scored again.
    """
    texts = [p["visual"] for p in plan["phases"]]
    if not traces.visual_by_text or any(t not in traces.visual_by_text for t in texts):
        return None
    phase = follow_phases(plan, traces.visual_by_text, len(traces.times))
    visual = _active_trace(plan, traces.visual_by_text, phase, "visual")
    return EpisodeTraces(
        traces.episode, instruction, traces.source, traces.times, phase, visual, None, traces.visual_by_text
    )


def _device(module: Any) -> torch.device:
    try:
        return next(module.parameters()).device
    except (AttributeError, StopIteration):
        return torch.device("cpu")


def preference_pairs(labels: list[float], max_pairs: int = 0, seed: int = 0) -> list[tuple[int, int]]:
    """Index pairs (i, j) with different labels; at most ``max_pairs`` drawn at random (0 = all)."""
    pairs = [(i, j) for i, j in itertools.combinations(range(len(labels)), 2) if labels[i] != labels[j]]
    if max_pairs and len(pairs) > max_pairs:
        pairs = random.Random(seed).sample(pairs, max_pairs)
    return pairs


def preference_accuracy(scores: list[float], labels: list[float], pairs: list[tuple[int, int]]) -> float:
    """Fraction of pairs where sign(score_i - score_j) equals sign(label_i - label_j) (Eq. 11)."""
    if not pairs:
        return float("nan")

    def sign(x: float) -> int:
        return (x > 0) - (x < 0)

    correct = sum(sign(scores[i] - scores[j]) == sign(labels[i] - labels[j]) for i, j in pairs)
    return correct / len(pairs)


def binomial_se(p: float, n: int) -> float:
    return math.sqrt(p * (1 - p) / n) if n and not math.isnan(p) else float("nan")


def evaluate_preferences(
    traces: dict[str, list[EpisodeTraces]],
    episodes: list[Episode],
    label_keys: dict[str, str],
    max_pairs: int = 0,
    seed: int = 0,
) -> dict[str, Any]:
    """{family: {modality: {source: {accuracy, se, pairs, scores}}}} plus an ``average`` entry."""
    by_index = {ep.index: ep for ep in episodes}
    families = sorted({task_family(ep.task) for ep in episodes})
    results: dict[str, Any] = {}
    for family in families:
        results[family] = {}
        for modality, label_key in label_keys.items():
            results[family][modality] = {}
            for source, source_traces in traces.items():
                rows = [tr for tr in source_traces if task_family(tr.task) == family]
                scores = [tr.mean(modality) for tr in rows]
                if not rows or any(math.isnan(s) for s in scores):
                    continue
                labels = [float(by_index[tr.episode].label(label_key)) for tr in rows]
                pairs = preference_pairs(labels, max_pairs, seed)
                acc = preference_accuracy(scores, labels, pairs)
                results[family][modality][source] = {
                    "accuracy": acc,
                    "se": binomial_se(acc, len(pairs)),
                    "pairs": len(pairs),
                    "episodes": [tr.episode for tr in rows],
                    "scores": scores,
                    "labels": labels,
                }
    average: dict[str, Any] = {}
    for modality in label_keys:
        average[modality] = {}
        for source in traces:
            accs = [
                results[f][modality][source]["accuracy"]
                for f in families
                if source in results[f].get(modality, {})
                and not math.isnan(results[f][modality][source]["accuracy"])
            ]
            if accs:
                average[modality][source] = {"accuracy": sum(accs) / len(accs)}
    results["average"] = average
    return results


def format_table(results: dict[str, Any], names: dict[str, str]) -> str:
    """Markdown table like the paper's Table 2: accuracy (%) +- binomial SE, pairs in parentheses."""
    families = [f for f in results if f != "average"]
    header = (
        "| Verifier | "
        + " | ".join(
            f"{f.capitalize()} {s.upper() if s == 'gt' else 'Pred'}" for f in families for s in SOURCES
        )
        + " | Avg GT | Avg Pred |"
    )
    lines = [header, "|" + "---|" * (2 + 2 * len(families) + 1)]
    for modality, name in names.items():
        cells = []
        for f in families:
            for s in SOURCES:
                r = results[f].get(modality, {}).get(s)
                cells.append(
                    "-"
                    if r is None or r["accuracy"] is None or math.isnan(r["accuracy"])
                    else f"{100 * r['accuracy']:.1f} ± {100 * r['se']:.1f} ({r['pairs']})"
                )
        for s in SOURCES:
            r = results["average"].get(modality, {}).get(s)
            cells.append("-" if r is None else f"{100 * r['accuracy']:.1f}")
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def plot_reward_traces(
    traces: list[EpisodeTraces], plan: dict[str, Any], path: str | Path, title: str = ""
) -> Path:
    """Visual (left) and tactile (right) reward over an episode, one line per objective, phase switches
    marked; GT solid, Pred dashed (Fig. 5)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with_tactile = any(tr.tactile_by_text for tr in traces)
    fig, axes = plt.subplots(
        1, 2 if with_tactile else 1, figsize=(11 if with_tactile else 6, 3.6), squeeze=False
    )
    axes = axes[0]
    style = {"gt": "-", "pred": "--"}
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    panels = [(axes[0], "visual_by_text", "visual reward")]
    if with_tactile:
        panels.append((axes[1], "tactile_by_text", "tactile reward"))
    for ax, attr, label in panels:
        texts: list[str] = []
        for tr in traces:
            for text, values in getattr(tr, attr).items():
                if text not in texts:
                    texts.append(text)
                ax.plot(
                    tr.times.numpy(),
                    values.numpy(),
                    style[tr.source],
                    color=colors[texts.index(text) % len(colors)],
                    label=f"{text} ({tr.source.upper() if tr.source == 'gt' else 'Pred'})",
                )
        ref = traces[0]
        switches = (torch.nonzero(ref.phase[1:] != ref.phase[:-1]).flatten() + 1).tolist()
        for k, idx in enumerate(switches):
            ax.axvline(
                float(ref.times[idx]), color="gray", linestyle=":", label="phase switch" if k == 0 else None
            )
        ax.set_xlabel("step")
        ax.set_ylabel(label)
        ax.legend(fontsize=6, loc="best")
    if "visual_threshold" in str(plan.get("phases")):
        axes[0].axhline(0.7, color="black", linewidth=0.5)
    fig.suptitle(title or plan.get("instruction", ""), fontsize=9)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
