"""Recorded episodes for training and evaluating the verifiers, and their world-model latents.

Reads a LeRobotDataset v3 (frames, ``label.contact_state``, ``label.progress``) plus the per-episode labels in
``meta/vital_episode_labels.jsonl`` (goal, visual_success, contact_success, quality, source), and computes,
through any :class:`~lerobot_vital.steering.interfaces.LatentWorldModel`, the ground-truth tactile latents
(``encode`` of the real observation) and the predicted ones (``encode`` at t, ``step`` with the real actions
a_t..a_{t+F-1}, compared with the observation at t+F; the paper's sliding-window protocol).
"""

from __future__ import annotations

import json
import logging
import random
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from torch import Tensor
from tqdm import tqdm

from lerobot_vital.steering.interfaces import STATE_KEY, LatentWorldModel

logger = logging.getLogger(__name__)

EPISODE_LABELS_FILE = "meta/vital_episode_labels.jsonl"
CONTACT_STATE_KEY = "label.contact_state"
PROGRESS_KEY = "label.progress"
ACTION_KEY = "action"


@dataclass
class Episode:
    """One recorded episode, frames as float tensors in [0, 1]."""

    index: int
    task: str
    frames: dict[str, Tensor]  # image key -> (T, 3, H, W)
    state: Tensor  # (T, S)
    action: Tensor  # (T, A)
    contact_state: Tensor | None = None  # (T,) int64
    progress: Tensor | None = None  # (T,) float32
    labels: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.state.shape[0])

    def label(self, key: str) -> Any:
        if key not in self.labels:
            raise KeyError(
                f"episode {self.index} has no label {key!r} in {EPISODE_LABELS_FILE}; it has {sorted(self.labels)}"
            )
        return self.labels[key]


def read_episode_labels(root: str | Path) -> dict[int, dict[str, Any]]:
    """``meta/vital_episode_labels.jsonl`` as {episode_index: labels}; empty if the file is absent."""
    path = Path(root) / EPISODE_LABELS_FILE
    if not path.is_file():
        return {}
    out: dict[int, dict[str, Any]] = {}
    for n, line in enumerate(path.read_text().splitlines()):
        if not line.strip():
            continue
        row = json.loads(line)
        key = "episode_index" if "episode_index" in row else "episode"
        if key not in row:
            raise KeyError(f"{path}:{n + 1}: no 'episode_index' key")
        out[int(row[key])] = row
    return out


def _to_float_frames(x: Tensor) -> Tensor:
    x = x.float()
    return x / 255.0 if x.max() > 1.5 else x


def load_episodes(
    root: str | Path,
    repo_id: str | None = None,
    episodes: list[int] | None = None,
    image_keys: list[str] | None = None,
    show_progress: bool = True,
) -> list[Episode]:
    """Load whole episodes of a local LeRobotDataset (all frames of each video decoded in one call)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = Path(root)
    if not (root / "meta" / "info.json").is_file():
        raise FileNotFoundError(f"dataset root {root} has no meta/info.json (not a LeRobotDataset)")
    dataset = LeRobotDataset(repo_id or f"local/{root.name}", root=root)
    meta = dataset.meta
    camera_keys = list(meta.camera_keys)
    keys = camera_keys if image_keys is None else list(image_keys)
    missing = [k for k in keys if k not in camera_keys]
    if missing:
        raise KeyError(f"{root}: no image feature(s) {missing}; it has {camera_keys}")
    episode_labels = read_episode_labels(root)
    indices = list(range(meta.total_episodes)) if episodes is None else list(episodes)
    hf = dataset.hf_dataset
    out = []
    for ep in tqdm(indices, desc="loading episodes", disable=not show_progress):
        info = meta.episodes[ep]
        start, stop = int(info["dataset_from_index"]), int(info["dataset_to_index"])
        rows = hf.select(range(start, stop)).with_format("torch")
        cols = rows[:]
        frames = _episode_frames(dataset, ep, cols, keys, start)
        task_idx = int(cols["task_index"][0])
        task = str(meta.tasks.iloc[task_idx].name)
        contact = cols[CONTACT_STATE_KEY].reshape(-1).long() if CONTACT_STATE_KEY in cols else None
        progress = cols[PROGRESS_KEY].reshape(-1).float() if PROGRESS_KEY in cols else None
        out.append(
            Episode(
                index=ep,
                task=task,
                frames=frames,
                state=cols[STATE_KEY].float(),
                action=cols[ACTION_KEY].float(),
                contact_state=contact,
                progress=progress,
                labels=episode_labels.get(ep, {}),
            )
        )
    return out


def _episode_frames(
    dataset: Any, ep: int, cols: dict[str, Any], keys: list[str], start: int
) -> dict[str, Tensor]:
    video_keys = [k for k in keys if k in dataset.meta.video_keys]
    frames: dict[str, Tensor] = {}
    for key in keys:
        if key not in video_keys:
            frames[key] = _to_float_frames(torch.stack(list(cols[key])))
    if video_keys:
        timestamps = [float(t) for t in cols["timestamp"]]
        try:
            reader = dataset._ensure_reader()
            decoded = reader._query_videos({k: timestamps for k in video_keys}, ep)
        except (AttributeError, TypeError):  # private reader API changed: decode frame by frame
            decoded = {
                k: torch.stack([dataset[start + i][k] for i in range(len(timestamps))]) for k in video_keys
            }
        for key in video_keys:
            frames[key] = _to_float_frames(decoded[key])
    return frames


def split_episodes(
    indices: list[int], val_fraction: float, seed: int, strata: dict[int, Any] | None = None
) -> tuple[list[int], list[int]]:
    """Deterministic train / held-out split of episode indices.

    With ``strata`` (episode -> group key, e.g. its task and outcome labels) the held-out share is taken
    from every group, so each outcome is represented in the held-out episodes (preference pairs need
    rollouts whose labels differ).
    """
    if not 0.0 <= val_fraction < 1.0:
        raise ValueError(f"val_fraction must be in [0, 1), got {val_fraction}")
    rng = random.Random(seed)
    groups: dict[Any, list[int]] = {}
    for i in sorted(indices):
        groups.setdefault(strata.get(i) if strata else None, []).append(i)
    val: list[int] = []
    for key in sorted(groups, key=repr):
        members = groups[key]
        rng.shuffle(members)
        n_val = int(round(len(members) * val_fraction))
        if strata and n_val == 0 and len(members) >= 2 and val_fraction > 0:
            n_val = 1
        val += members[:n_val]
    val_set = set(val)
    return sorted(i for i in indices if i not in val_set), sorted(val_set)


def outcome_strata(
    episodes_labels: dict[int, dict[str, Any]],
    keys: tuple[str, ...] = ("task", "visual_success", "contact_success"),
) -> dict[int, tuple]:
    """Episode -> (task, visual_success, contact_success) for a stratified split."""
    return {i: tuple(row.get(k) for k in keys) for i, row in episodes_labels.items()}


def tactile_window_size(world_model: Any) -> int:
    config = getattr(world_model, "config", None)
    return int(getattr(config, "tactile_window", getattr(world_model, "tactile_window", 1)) or 1)


def observation_at(
    episode: Episode, t: Tensor, keys: list[str], tactile_key: str | None, window: int
) -> dict[str, Tensor]:
    """The observation dict at times ``t`` (B,), tactile as a (B, W, 3, H, W) window (clamped at the start)."""
    obs: dict[str, Tensor] = {STATE_KEY: episode.state[t]}
    for key in keys:
        if key == tactile_key and window > 1:
            offsets = torch.arange(-window + 1, 1)
            idx = (t[:, None] + offsets[None]).clamp_min(0)  # (B, W)
            obs[key] = episode.frames[key][idx]
        else:
            obs[key] = episode.frames[key][t]
    return obs


@torch.no_grad()
def encode_episode(
    world_model: LatentWorldModel, episode: Episode, batch_size: int = 64, stride: int = 1
) -> dict[str, Tensor]:
    """Ground-truth latents of every ``stride``-th frame (0, stride, ...): key -> (T', P, D) (and the state)."""
    keys = _model_keys(world_model, episode)
    window = tactile_window_size(world_model)
    times = torch.arange(0, len(episode), stride)
    chunks: list[dict[str, Tensor]] = []
    for s in range(0, len(times), batch_size):
        t = times[s : s + batch_size]
        lat = world_model.encode(
            to_device(observation_at(episode, t, keys, world_model.tactile_key, window), world_model)
        )
        chunks.append({k: v.detach().float().cpu() for k, v in lat.items()})
    return {k: torch.cat([c[k] for c in chunks]) for k in chunks[0]}


@torch.no_grad()
def predict_episode(
    world_model: LatentWorldModel,
    episode: Episode,
    decode_keys: list[str] | None = None,
    batch_size: int = 32,
    stride: int = 1,
    encoded: dict[str, Tensor] | None = None,
) -> tuple[Tensor, dict[str, Tensor], dict[str, Tensor]]:
    """One-block predictions over the episode: for t in [0, T-F) (every ``stride``-th), encode obs_t, step
    a_t..a_{t+F-1}.

    ``encoded``: the episode's latents from :func:`encode_episode` with the same ``stride``; the
    predictions start from those instead of encoding the frames again (encoding is most of the cost).

    Returns ``(target_t (N,), predicted latents key -> (N, P, D), decoded frames key -> (N, 3, H, W))``, the
    predictions being of the frames at ``target_t = t + F``.
    """
    f = int(world_model.block_size)
    n = len(episode) - f
    if n <= 0:
        return torch.zeros(0, dtype=torch.long), {}, {}
    keys = _model_keys(world_model, episode)
    window = tactile_window_size(world_model)
    starts = torch.arange(0, n, stride)
    if encoded is not None:
        expected = len(range(0, len(episode), stride))
        lengths = {k: len(v) for k, v in encoded.items()}
        if set(lengths.values()) != {expected}:
            raise ValueError(
                f"encoded latents of episode {episode.index} have lengths {lengths}; encode_episode with "
                f"stride {stride} gives {expected} per key"
            )
    lat_chunks, img_chunks = [], []
    for s in range(0, len(starts), batch_size):
        t = starts[s : s + batch_size]
        if encoded is None:
            obs = to_device(observation_at(episode, t, keys, world_model.tactile_key, window), world_model)
            latent = world_model.encode(obs)
        else:  # starts are every stride-th frame from 0, as the encoded times are
            latent = to_device({k: v[s : s + len(t)] for k, v in encoded.items()}, world_model)
        actions = episode.action[t[:, None] + torch.arange(f)[None]]  # (B, F, A)
        pred = world_model.step(latent, actions.to(_device(world_model)))
        lat_chunks.append({k: v.detach().float().cpu() for k, v in pred.items()})
        if decode_keys:
            dec = world_model.decode(pred, keys=decode_keys)
            img_chunks.append({k: dec[k].detach().float().clamp(0, 1).cpu() for k in decode_keys})
    latents = {k: torch.cat([c[k] for c in lat_chunks]) for k in lat_chunks[0]}
    images = {k: torch.cat([c[k] for c in img_chunks]) for k in img_chunks[0]} if img_chunks else {}
    return starts + f, latents, images


def _model_keys(world_model: Any, episode: Episode) -> list[str]:
    keys = list(getattr(world_model, "camera_keys", []) or [])
    if world_model.tactile_key:
        keys.append(world_model.tactile_key)
    missing = [k for k in keys if k not in episode.frames]
    if missing:
        raise KeyError(
            f"episode {episode.index} has no {missing} needed by the world model; it has {sorted(episode.frames)}"
        )
    return keys


def _device(module: Any) -> torch.device:
    try:
        return next(module.parameters()).device
    except (AttributeError, StopIteration):
        return torch.device("cpu")


def to_device(obs: dict[str, Tensor], module: Any) -> dict[str, Tensor]:
    """``obs``'s tensors on the device of ``module``'s parameters (CPU for a module without any)."""
    dev = _device(module)
    return {k: v.to(dev) for k, v in obs.items()}
