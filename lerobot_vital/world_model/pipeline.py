"""End-to-end training pipeline: dataset -> frame cache -> (autoencoder) -> latent cache -> dynamics
(-> decoders for frozen pretrained encoders) -> saved model. Used by ``lerobot-vital-train-world-model``."""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass, field
from pathlib import Path

import torch

from lerobot_vital.world_model.cache import (
    FRAMES_DIR,
    CacheConfig,
    FrameCache,
    build_frame_cache,
    build_latent_cache,
    load_latent_cache,
)
from lerobot_vital.world_model.configuration import VitalWorldModelConfig
from lerobot_vital.world_model.evaluation import latent_rollout_errors
from lerobot_vital.world_model.model import VitalWorldModel
from lerobot_vital.world_model.trainer import (
    AutoencoderTrainConfig,
    DynamicsTrainConfig,
    branch_windows,
    seed_everything,
    split_episodes,
    train_autoencoder,
    train_dynamics,
)

logger = logging.getLogger(__name__)


@dataclass
class TrainWorldModelConfig:
    """Train a ViTaL world model from a LeRobotDataset v3 (``--config_path configs/world_model/sim.yaml``)."""

    #: local root of the LeRobotDataset (with meta/info.json).
    dataset_root: str = "data/vital_sim"
    #: repo id of the dataset (only used as its name when the root is local).
    repo_id: str = "local/vital_sim"
    #: where checkpoints, the final model (``pretrained_model/``) and ``train_info.json`` go.
    output_dir: str = "outputs/world_model"
    model: VitalWorldModelConfig = field(default_factory=VitalWorldModelConfig)
    cache: CacheConfig = field(default_factory=CacheConfig)
    autoencoder: AutoencoderTrainConfig = field(default_factory=AutoencoderTrainConfig)
    dynamics: DynamicsTrainConfig = field(default_factory=DynamicsTrainConfig)
    #: start from this trained world model (a ``pretrained_model`` directory) instead of ``model``: its
    #: encoders, decoders and normalisation stay as they are and only its dynamics trains on.
    init_from: str | None = None
    #: candidate sets recorded with their branches (``lerobot-vital-record-candidates``; files or
    #: directories): the dynamics also trains on these sibling futures (``dynamics.branch_fraction``).
    branches: list[str] = field(default_factory=list)
    #: whole episodes held out for validation / evaluation (paper 30).
    num_val_episodes: int = 30
    seed: int = 42
    #: fp16 mixed precision when CUDA is available.
    amp: bool = True
    #: log to Weights & Biases.
    wandb: bool = False
    wandb_project: str = "lerobot-vital"
    #: upload the final model to this Hub repo (``push_to_hub`` must be true).
    push_to_hub: bool = False
    hub_repo_id: str | None = None

    def __post_init__(self) -> None:
        if self.push_to_hub and not self.hub_repo_id:
            raise ValueError("push_to_hub=true needs hub_repo_id")
        if self.num_val_episodes < 0:
            raise ValueError(f"num_val_episodes must be >= 0, got {self.num_val_episodes}")


def open_dataset(root: str | Path, repo_id: str):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = Path(root)
    if not (root / "meta" / "info.json").is_file():
        raise FileNotFoundError(f"dataset_root={root} is not a LeRobotDataset (no meta/info.json)")
    return LeRobotDataset(repo_id, root=root)


def cache_root(cfg: TrainWorldModelConfig) -> Path:
    return Path(cfg.cache.cache_dir) if cfg.cache.cache_dir else Path(cfg.dataset_root) / "vital_cache"


#: the data a run in ``output_dir`` trains on, written when it starts and checked when it resumes.
TRAINING_DATA_FILE = "training_data.json"


def check_training_data(out: Path, dataset_root: str | Path, frames: FrameCache) -> None:
    """Refuse to resume (or reuse) a run of ``out`` that trained on other data; record the data of a new one.

    The data is identified by its frame and episode counts, so a moved dataset still resumes. Runs from
    before this record are checked against their ``train_info.json``.
    """
    current = {
        "dataset_root": str(Path(dataset_root).resolve()),
        "num_frames": int(frames.num_frames),
        "num_episodes": int(torch.unique(frames.episode_index).numel()),
    }
    marker = out / TRAINING_DATA_FILE
    previous = None
    if marker.is_file():
        previous = json.loads(marker.read_text())
    elif (out / "train_info.json").is_file():
        previous = {
            k: v for k, v in json.loads((out / "train_info.json").read_text()).items() if k in current
        }
    if previous is not None:
        changed = [k for k in ("num_frames", "num_episodes") if k in previous and previous[k] != current[k]]
        if changed:
            raise ValueError(
                f"output_dir={out} holds a world model trained on {previous.get('dataset_root')} "
                f"({', '.join(f'{k}={previous[k]}' for k in changed)}), but dataset_root={dataset_root} has "
                f"{', '.join(f'{k}={current[k]}' for k in changed)}: choose a new output_dir to train on this data"
            )
    if not marker.is_file():
        marker.write_text(json.dumps(current, indent=2))


def set_stats_from_frames(model: VitalWorldModel, frames: FrameCache, episodes: list[int]) -> None:
    sel = torch.isin(frames.episode_index, torch.tensor(episodes))
    a, s = frames.action[sel], frames.state[sel]
    model.set_normalization_stats(a.mean(0), a.std(0), s.mean(0), s.std(0))


def run_training(cfg: TrainWorldModelConfig) -> tuple[VitalWorldModel, dict]:
    from accelerate import Accelerator

    seed_everything(cfg.seed)
    cuda = torch.cuda.is_available()
    accelerator = Accelerator(mixed_precision="fp16" if (cfg.amp and cuda) else "no", cpu=not cuda)
    out = Path(cfg.output_dir)
    out.mkdir(parents=True, exist_ok=True)
    wandb_run = None
    if cfg.wandb and accelerator.is_main_process:
        import wandb

        wandb_run = wandb.init(
            project=cfg.wandb_project, config=json.loads(json.dumps(cfg, default=lambda o: o.__dict__))
        )

    dataset = open_dataset(cfg.dataset_root, cfg.repo_id)
    root = cache_root(cfg)
    m = cfg.model
    build_frame_cache(
        dataset, root, m.image_keys, m.state_key, m.action_key, m.image_size, cfg.cache, accelerator
    )
    frames = FrameCache(root / FRAMES_DIR)
    if accelerator.is_main_process:
        check_training_data(out, cfg.dataset_root, frames)
    train_eps, val_eps = split_episodes(frames.episode_index, cfg.num_val_episodes, cfg.seed)

    if cfg.init_from:
        model = VitalWorldModel.from_pretrained(cfg.init_from).to(accelerator.device)
        missing = [k for k in model.image_keys if k not in m.image_keys]
        if missing:
            raise ValueError(f"init_from={cfg.init_from} encodes {missing}, which model.* does not cache")
    else:
        model = VitalWorldModel(m).to(accelerator.device)
        set_stats_from_frames(model, frames, train_eps)
    trainable_enc = not cfg.init_from and any(
        e is not None and e.trainable and not e.config.pretrained_path
        for e in (model.rgb_encoder, model.tactile_encoder)
    )
    ae_losses: list[float] = []
    if trainable_enc:
        ae_losses = train_autoencoder(
            model,
            frames,
            train_eps,
            cfg.autoencoder,
            out / "checkpoints" / "autoencoder",
            seed=cfg.seed,
            accelerator=accelerator,
            wandb_run=wandb_run,
        )
    latent_dir = build_latent_cache(model, frames, root, cfg.cache, accelerator)
    latents = load_latent_cache(latent_dir)
    branches = None
    if cfg.branches:
        from lerobot_vital.verifiers.candidates import load_branches

        recorded = load_branches(cfg.branches)
        branches = branch_windows(model, recorded)
        logger.info(
            "%d candidate branches from %d steering steps", len(branches.step), len(recorded.complete)
        )
    val_fn = (
        (lambda: latent_rollout_errors(model, latents, frames, val_eps, 2, cfg.dynamics.val_windows))
        if val_eps
        else None
    )
    dyn_losses = train_dynamics(
        model,
        latents,
        frames,
        train_eps,
        cfg.dynamics,
        out / "checkpoints" / "dynamics",
        seed=cfg.seed,
        amp=cfg.amp,
        accelerator=accelerator,
        wandb_run=wandb_run,
        val_fn=val_fn,
        branches=branches,
    )
    if not trainable_enc and not cfg.init_from:
        ae_losses = train_autoencoder(
            model,
            frames,
            train_eps,
            cfg.autoencoder,
            out / "checkpoints" / "decoders",
            latents=latents,
            seed=cfg.seed,
            accelerator=accelerator,
            wandb_run=wandb_run,
        )
    info = {
        "dataset_root": str(cfg.dataset_root),
        "num_frames": frames.num_frames,
        "train_episodes": train_eps,
        "val_episodes": val_eps,
        "latent_cache": str(latent_dir),
        "final_autoencoder_loss": ae_losses[-1] if ae_losses else None,
        "final_dynamics_loss": dyn_losses[-1] if dyn_losses else None,
        "init_from": cfg.init_from,
        "branches": list(cfg.branches),
        "num_branches": 0 if branches is None else len(branches.step),
    }
    if val_eps:
        info["held_out"] = latent_rollout_errors(model, latents, frames, val_eps, 2, cfg.dynamics.val_windows)
    if accelerator.is_main_process:
        model.save_pretrained(out / "pretrained_model", card_data=info)
        (out / "train_info.json").write_text(json.dumps(info, indent=2))
        if cfg.push_to_hub:
            model.push_to_hub(cfg.hub_repo_id, **info)
    if wandb_run is not None:
        wandb_run.finish()
    return model, info
