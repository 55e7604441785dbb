"""Training of the simulated-benchmark verifiers from recorded episodes.

* :func:`train_tactile_alignment`: the tactile alignment head, contrastively against contact descriptions and
  the phase phrases (tables in ``contact_states.py``), on tactile latents from a world model.
* :func:`train_progress_model`: the text-conditioned progress reward model on (frame, objective, target)
  samples built by :func:`build_progress_samples`.
* :func:`train_latent_progress`: the progress head on a world model's latents, on candidate sets imagined
  as the steered policy imagines them, ranked by their real progress.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor, nn
from tqdm import tqdm

from lerobot_vital.verifiers.candidates import CandidateSets
from lerobot_vital.verifiers.contact_states import (
    CONTACT_DESCRIPTIONS,
    GOAL_REGION_STATES,
    PHRASE_RELEVANCE,
    contact_state_names,
    validate_tables,
)
from lerobot_vital.verifiers.data import Episode
from lerobot_vital.verifiers.latent_progress import LatentProgressVerifier
from lerobot_vital.verifiers.progress.modeling_progress import VitalProgressRewardModel
from lerobot_vital.verifiers.tactile import TactileAlignmentVerifier
from lerobot_vital.verifiers.task_texts import rival_texts, stage_progress, visual_stages

logger = logging.getLogger(__name__)


# ----------------------------------------------------------------------------------------------- tactile
@dataclass
class TactileTextTable:
    """The text side of the alignment: texts (V), which states each is a positive of, and phrase relevance."""

    texts: list[str]
    positive: Tensor  # (K, V) bool: state k takes text v as a positive
    phrases: list[str]
    relevance: Tensor  # (Q, K) float, NaN where a state is not ranked for a phrase


def build_text_table(state_names: list[str] | tuple[str, ...]) -> TactileTextTable:
    validate_tables(state_names)
    phrases = list(PHRASE_RELEVANCE)
    texts = [d for name in state_names for d in CONTACT_DESCRIPTIONS[name]] + phrases
    positive = torch.zeros(len(state_names), len(texts), dtype=torch.bool)
    col = 0
    for k, name in enumerate(state_names):
        n = len(CONTACT_DESCRIPTIONS[name])
        positive[k, col : col + n] = True
        col += n
    relevance = torch.full((len(phrases), len(state_names)), float("nan"))
    for q, phrase in enumerate(phrases):
        for k, name in enumerate(state_names):
            if name in PHRASE_RELEVANCE[phrase]:
                relevance[q, k] = PHRASE_RELEVANCE[phrase][name]
                if PHRASE_RELEVANCE[phrase][name] >= 1.0:
                    positive[k, col + q] = True
    return TactileTextTable(texts, positive, phrases, relevance)


def tactile_alignment_loss(
    tactile_emb: Tensor,
    states: Tensor,
    text_emb: Tensor,
    table: TactileTextTable,
    phrase_emb: Tensor,
    temperature: float,
    margin: float = 0.1,
    rank_weight: float = 1.0,
) -> tuple[Tensor, dict[str, float]]:
    """Multi-positive InfoNCE over the text table plus a pairwise logistic ranking loss per phrase: for two
    latents whose states differ in relevance to a phrase by d > 0, the more relevant one's cosine should
    exceed the other's by ``margin * d``.

    tactile_emb (B, E) unit, states (B,) int, text_emb (V, E) unit, phrase_emb (Q, E) unit.
    """
    logits = tactile_emb @ text_emb.T / temperature  # (B, V)
    pos = table.positive.to(logits.device)[states]  # (B, V)
    nce = (torch.logsumexp(logits, -1) - torch.logsumexp(logits.masked_fill(~pos, float("-inf")), -1)).mean()

    cos = tactile_emb @ phrase_emb.T  # (B, Q)
    rel = table.relevance.to(cos.device)[:, states].T  # (B, Q)
    diff_rel = rel[:, None, :] - rel[None, :, :]  # (B, B, Q): rel_i - rel_j
    diff_cos = cos[:, None, :] - cos[None, :, :]
    mask = diff_rel > 0  # NaN (unranked state) compares False
    diff_rel = diff_rel.nan_to_num(0.0)  # keep the masked-out entries finite for the backward pass
    # logistic ranking at the contrastive temperature, so both terms pull with comparable strength
    ranked = nn.functional.softplus((margin * diff_rel - diff_cos) / temperature)[mask]
    rank = ranked.mean() if ranked.numel() else cos.sum() * 0.0
    loss = nce + rank_weight * rank
    return loss, {"loss": loss.item(), "nce": nce.item(), "rank": rank.item()}


def train_tactile_alignment(
    verifier: TactileAlignmentVerifier,
    latents: Tensor,
    states: Tensor,
    steps: int = 2000,
    batch_size: int = 128,
    learning_rate: float = 1e-3,
    weight_decay: float = 1e-4,
    margin: float = 0.1,
    rank_weight: float = 1.0,
    seed: int = 0,
    show_progress: bool = True,
) -> list[float]:
    """Fit the head on tactile latents (N, P, D) labelled with contact states (N,); class-balanced batches.

    Returns the loss per step.
    """
    if latents.shape[0] != states.shape[0] or latents.shape[0] == 0:
        raise ValueError(
            f"latents {tuple(latents.shape)} and states {tuple(states.shape)} must be non-empty and aligned"
        )
    names = list(verifier.config.contact_state_names)
    if int(states.max()) >= len(names) or int(states.min()) < 0:
        raise ValueError(
            f"label.contact_state values must be in [0, {len(names)}) (contact_state_names), got {states.unique().tolist()}"
        )
    table = build_text_table(names)
    verifier.set_latent_statistics(
        latents[torch.randperm(len(latents), generator=torch.Generator().manual_seed(seed))[:4096]]
    )
    text_emb = verifier.embed_texts(table.texts)
    phrase_emb = verifier.embed_texts(table.phrases)
    device = next(verifier.head.parameters()).device
    text_emb, phrase_emb = text_emb.to(device), phrase_emb.to(device)

    counts = torch.bincount(states, minlength=len(names)).float()
    sample_weight = (1.0 / counts.clamp_min(1))[states]
    generator = torch.Generator().manual_seed(seed)
    optimizer = torch.optim.AdamW(verifier.get_optim_params(), lr=learning_rate, weight_decay=weight_decay)
    scheduler = torch.optim.lr_scheduler.CosineAnnealingLR(
        optimizer, T_max=max(steps, 1), eta_min=learning_rate * 0.05
    )
    verifier.train()
    losses = []
    bar = tqdm(range(steps), desc="tactile alignment", disable=not show_progress)
    for _ in bar:
        idx = torch.multinomial(sample_weight, batch_size, replacement=True, generator=generator)
        emb = verifier.embed_tactile(latents[idx].to(device, torch.float32))
        loss, info = tactile_alignment_loss(
            emb,
            states[idx].to(device),
            text_emb,
            table,
            phrase_emb,
            verifier.config.temperature,
            margin,
            rank_weight,
        )
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        nn.utils.clip_grad_norm_(verifier.get_optim_params(), 1.0)
        optimizer.step()
        scheduler.step()
        losses.append(info["loss"])
        bar.set_postfix(loss=f"{info['loss']:.3f}", rank=f"{info['rank']:.3f}")
    verifier.eval()
    return losses


# ----------------------------------------------------------------------------------------------- visual
@dataclass
class ProgressSamples:
    """(frame, text, target) samples; frames stored once as uint8 (M, 3, H, W)."""

    frames: Tensor  # (M, 3, H, W) uint8
    frame_index: Tensor  # (N,) into frames
    text_index: Tensor  # (N,) into texts
    targets: Tensor  # (N,) float in [0, 1]
    texts: list[str]

    def __len__(self) -> int:
        return int(self.targets.shape[0])


def _acted_on_a_goal_region(episode: Episode) -> bool:
    if episode.contact_state is None:
        return True  # no per-frame labels: trust visual_success alone
    names = contact_state_names()
    region = [i for i, n in enumerate(names) if n in GOAL_REGION_STATES]
    return bool(torch.isin(episode.contact_state, torch.tensor(region)).any())


def episode_progress_targets(
    episode: Episode,
    direction_weight: float = 0.6,
    ramp_fraction: float = 0.5,
) -> list[tuple[str, Tensor]]:
    """Per-frame targets (T,) for each visual objective of the episode's instruction.

    A stage's target is its share of ``label.progress`` (stages split the episode's progress evenly). For a
    goal with rivals (``GOAL_GROUPS``) the episode's ``visual_success`` label adds goal direction: the region
    the robot went to (the commanded goal if visual_success, else its rival) gets a target that ramps up to
    ``direction_weight`` over the first ``ramp_fraction`` of the episode, the other gets 0. A failed episode
    that never acted on any goal region (no frame in a ``GOAL_REGION_STATES`` state, e.g. a rollout that
    dropped the eraser) went to neither: every goal's target is its progress alone.
    """
    if episode.progress is None:
        raise KeyError(f"episode {episode.index} has no 'label.progress' feature")
    t_len = len(episode)
    stages = visual_stages(episode.task)
    ramp = (torch.arange(t_len, dtype=torch.float32) / max(ramp_fraction * t_len, 1.0)).clamp(0, 1)
    vs = episode.labels.get("visual_success")
    out: list[tuple[str, Tensor]] = []
    for k, text in enumerate(stages):
        target = torch.tensor([stage_progress(float(p), len(stages), k) for p in episode.progress])
        rivals = rival_texts(text)
        if rivals and vs is not None:
            went = direction_weight * ramp
            if bool(vs):
                target = torch.maximum(target, went)
                out.extend((r, torch.zeros(t_len)) for r in rivals)
            elif _acted_on_a_goal_region(episode):
                out.extend((r, went) for r in rivals)
            else:
                out.extend((r, torch.zeros(t_len)) for r in rivals)
        out.append((text, target))
    return out


def build_progress_samples(
    episodes: list[Episode],
    image_key: str,
    predicted: dict[int, tuple[Tensor, Tensor]] | None = None,
    direction_weight: float = 0.6,
    ramp_fraction: float = 0.5,
) -> ProgressSamples:
    """Samples from real frames and, when given, world-model predictions ``{episode: (target_t, frames)}``."""
    frames, f_idx, t_idx, targets = [], [], [], []
    texts: dict[str, int] = {}
    offset = 0
    for ep in episodes:
        if image_key not in ep.frames:
            raise KeyError(f"episode {ep.index} has no {image_key!r}; it has {sorted(ep.frames)}")
        per_text = episode_progress_targets(ep, direction_weight, ramp_fraction)
        sources = [(torch.arange(len(ep)), ep.frames[image_key])]
        if predicted and ep.index in predicted:
            sources.append(predicted[ep.index])
        for times, imgs in sources:
            frames.append((imgs.clamp(0, 1) * 255).round().to(torch.uint8))
            for text, target in per_text:
                tid = texts.setdefault(text, len(texts))
                f_idx.append(offset + torch.arange(len(times)))
                t_idx.append(torch.full((len(times),), tid))
                targets.append(target[times])
            offset += len(times)
    return ProgressSamples(
        frames=torch.cat(frames),
        frame_index=torch.cat(f_idx),
        text_index=torch.cat(t_idx),
        targets=torch.cat(targets).float(),
        texts=list(texts),
    )


def train_progress_model(
    model: VitalProgressRewardModel,
    samples: ProgressSamples,
    steps: int = 3000,
    batch_size: int = 64,
    learning_rate: float | None = None,
    seed: int = 0,
    show_progress: bool = True,
    candidates: CandidateSets | None = None,
    ranking_weight: float = 1.0,
    ranking_sets: int = 8,
    ranking_margin: float = 0.01,
) -> list[float]:
    """Fit the reward model on the samples (AdamW, cosine schedule). Returns the loss per step.

    With ``candidates`` (sibling futures of steering steps, labelled by their real progress), each step also
    adds ``ranking_weight`` x the pairwise ranking loss of ``ranking_sets`` of them
    (:meth:`~VitalProgressRewardModel.ranking_loss_on_sets`) on the model's camera, their real final frames
    or, where the sets hold them, the world model's imagined ones (each step one of the two, at random):
    what mode selection asks of the verifier is to order siblings - as the world model imagines them - by
    their real progress, which per-frame progress targets alone teach only loosely.
    """
    if len(samples) == 0:
        raise ValueError("no progress samples to train on")
    pools = []  # (S, N, 3, H, W) uint8 frames to rank: the real ones, then the imagined ones if any
    if candidates is not None:
        keep = np.flatnonzero(np.ptp(candidates.progress, axis=1) > ranking_margin)
        if len(keep) == 0:
            raise ValueError(
                f"no candidate set's progress spreads by more than ranking_margin={ranking_margin}"
            )
        where = "the progress model's candidate sets"
        pools.append(candidates.camera_frames(model.config.image_key, where))
        if model.config.image_key in candidates.imagined:
            pools.append(candidates.camera_frames(model.config.image_key, where, "imagined"))
        logger.info(
            "ranking on %d of %d candidate sets, %d frame sources", len(keep), len(candidates), len(pools)
        )
    lr = learning_rate or model.config.learning_rate
    optimizer = torch.optim.AdamW(model.get_optim_params(), lr=lr, weight_decay=model.config.weight_decay)
    scheduler = torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, T_max=max(steps, 1), eta_min=lr * 0.05)
    generator = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed)
    model.set_text_vocabulary(samples.texts + (candidates.texts if pools else []))
    model.train()
    losses = []
    bar = tqdm(range(steps), desc="progress model", disable=not show_progress)
    for _ in bar:
        idx = torch.randint(0, len(samples), (batch_size,), generator=generator)
        frames = samples.frames[samples.frame_index[idx]].float() / 255.0
        texts = [samples.texts[int(i)] for i in samples.text_index[idx]]
        loss, info = model.loss_on_samples(frames, texts, samples.targets[idx])
        if pools:
            pick = keep[torch.randint(0, len(keep), (ranking_sets,), generator=generator).numpy()]
            source = pools[int(torch.randint(0, len(pools), (1,), generator=generator))]
            rank_loss, rank_info = model.ranking_loss_on_sets(
                torch.from_numpy(source[pick]).float() / 255.0,
                [candidates.texts[i] for i in pick],
                torch.from_numpy(candidates.progress[pick]),
                ranking_margin,
            )
            loss = loss + ranking_weight * rank_loss
            info = {**info, **rank_info, "loss": loss.item()}
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        nn.utils.clip_grad_norm_(model.get_optim_params(), 1.0)
        optimizer.step()
        scheduler.step()
        losses.append(info["loss"])
        postfix = {"loss": f"{info['loss']:.3f}", "mae": f"{info['progress_mae']:.3f}"}
        if "pair_accuracy" in info:
            postfix["pairs"] = f"{info['pair_accuracy']:.2f}"
        bar.set_postfix(postfix)
    model.eval()
    return losses


# ------------------------------------------------------------------------------------ latent progress
def _trajectory_rows(draw: list[dict[str, np.ndarray]], idx: np.ndarray) -> list[dict[str, Tensor]]:
    """Rows ``idx`` of an imagined draw (per chunk, key -> (S, N, ...)) -> per chunk, key -> (len * N, ...)."""
    return [{k: torch.from_numpy(v[idx]).flatten(0, 1).float() for k, v in chunk.items()} for chunk in draw]


def train_latent_progress(
    model: LatentProgressVerifier,
    draws: list[list[dict[str, np.ndarray]]],
    progress: np.ndarray,
    texts: list[str],
    steps: int = 600,
    batch_sets: int = 16,
    learning_rate: float = 1e-3,
    weight_decay: float = 1e-2,
    margin: float = 0.01,
    progress_weight: float = 1.0,
    seed: int = 0,
    show_progress: bool = True,
) -> list[float]:
    """Fit the latent progress head on imagined candidate sets (AdamW, one-cycle schedule); returns the loss
    per step. ``draws``: one or more imaginations of the same S sets, each the latents after each chunk of
    the lookahead, key -> (S, N, ...) (e.g. float16); each batch takes ``batch_sets`` sets, each from one of
    the draws at random; ``progress`` (S, N) the candidates' real progress, ``texts`` (S,) the sets' visual
    objectives."""
    s, n = progress.shape
    if s == 0:
        raise ValueError("no candidate sets to train the latent progress head on")
    for i, draw in enumerate(draws):
        for j, chunk in enumerate(draw):
            for key, v in chunk.items():
                if v.shape[:2] != (s, n):
                    raise ValueError(
                        f"imagined draw {i}, chunk {j}, {key!r}: shape {v.shape}, expected ({s}, {n}, ...)"
                    )
    generator = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed)
    sample = torch.randperm(s, generator=generator)[: max(1, 4096 // n)].numpy()
    model.set_normalization(_trajectory_rows(draws[0], sample), texts)
    params = [p for name, p in model.named_parameters() if not name.startswith("text_encoder.")]
    optimizer = torch.optim.AdamW(params, lr=learning_rate, weight_decay=weight_decay)
    scheduler = torch.optim.lr_scheduler.OneCycleLR(
        optimizer, learning_rate, total_steps=max(steps, 1), pct_start=0.1
    )
    model.train()
    losses = []
    bar = tqdm(range(steps), desc="latent progress", disable=not show_progress)
    for _ in bar:
        idx = torch.randint(0, s, (batch_sets,), generator=generator).numpy()
        which = torch.randint(0, len(draws), (batch_sets,), generator=generator).numpy()
        rows = [_trajectory_rows(draws[w], idx[i : i + 1]) for i, w in enumerate(which)]
        trajectory = [
            {k: torch.cat([r[j][k] for r in rows]) for k in rows[0][j]} for j in range(len(rows[0]))
        ]
        loss, info = model.loss(
            trajectory, [texts[i] for i in idx], torch.from_numpy(progress[idx]), margin, progress_weight
        )
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        nn.utils.clip_grad_norm_(params, 1.0)
        optimizer.step()
        scheduler.step()
        losses.append(info["loss"])
        bar.set_postfix({"loss": f"{info['loss']:.3f}", "pairs": f"{info['pair_accuracy']:.2f}"})
    model.eval()
    return losses


@torch.no_grad()
def score_latent_sets(
    model: LatentProgressVerifier,
    draw: list[dict[str, np.ndarray]],
    texts: list[str],
    batch_sets: int = 64,
) -> np.ndarray:
    """(S, N) scores of imagined candidate sets: the latents after each chunk, key -> (S, N, ...); texts (S,)."""
    s, n = next(iter(draw[0].values())).shape[:2]
    out = np.zeros((s, n), np.float64)
    for lo in range(0, s, batch_sets):
        idx = np.arange(lo, min(lo + batch_sets, s))
        logit = model.logits(
            _trajectory_rows(draw, idx), [t for t in texts[lo : idx[-1] + 1] for _ in range(n)]
        )
        out[idx] = torch.sigmoid(logit).view(len(idx), n).numpy()
    return out
