"""Training stages of the world model: autoencoders (encoder+decoder or decoder only) and dynamics.

Both stages sample their batches from per-step seeded generators and reseed the global RNG (dropout) at
every step, so a run resumed from a checkpoint continues exactly as the uninterrupted run would.
Checkpoints are written to a temporary directory and renamed; the ``last`` pointer moves only after the
new checkpoint is complete, and older ones are pruned after that.
"""

from __future__ import annotations

import logging
import os
import random
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import torch
import torch.nn.functional as F  # noqa: N812
from torch import Tensor, nn
from tqdm import tqdm

from lerobot_vital.world_model.cache import FrameCache
from lerobot_vital.world_model.decoders import PatchDiscriminator
from lerobot_vital.world_model.losses import (
    ActionNoiser,
    OptionalLPIPS,
    adaptive_gan_weight,
    foreground_mask,
    hinge_d_loss,
    reconstruction_loss,
    within_group,
)
from lerobot_vital.world_model.model import VitalWorldModel

logger = logging.getLogger(__name__)


@dataclass
class DynamicsTrainConfig:
    """Multi-step rollout training of the latent dynamics (App. B.2 table)."""

    #: optimisation steps (paper 100k on a GPU).
    steps: int = 2000
    #: sequences per step (paper 16).
    batch_size: int = 16
    #: rollout horizon k is drawn uniformly from this list at each step (paper {3, 4, 5}).
    rollout_horizons: list[int] = field(default_factory=lambda: [3, 4, 5])
    #: AdamW learning rates per group (paper: 5e-5 / 5e-4 / 5e-5).
    lr_transformer: float = 5e-5
    lr_action_and_pos: float = 5e-4
    lr_proj_and_heads: float = 5e-5
    weight_decay: float = 0.01
    #: gradient-norm clip (0 disables).
    grad_clip: float = 1.0
    #: weight of the normalised-state MSE next to the per-modality latent MSEs.
    state_loss_weight: float = 1.0
    #: DDIM-schedule action noise: diffusion steps, Geometric p, final masking probability (linear ramp).
    action_noise: bool = True
    noise_timesteps: int = 100
    noise_p: float = 0.05
    max_mask_prob: float = 0.5
    log_every: int = 50
    save_every: int = 500
    #: held-out latent rollout evaluation every this many steps (0 disables), on this many windows.
    val_every: int = 500
    val_windows: int = 256
    #: with candidate branches given (``lerobot-vital-train-world-model --branches``), the share of steps
    #: whose batch is drawn from them: sibling futures of the same state under different action chunks.
    branch_fraction: float = 0.5
    #: how a batch of branches is drawn: "windows" (``batch_size`` complete candidates of any steps) or
    #: "steps" (every complete candidate of ``branch_steps_per_batch`` steering steps, so that the batch
    #: holds siblings to compare; the sibling loss needs it).
    branch_batches: str = "windows"
    branch_steps_per_batch: int = 4
    #: with "steps": draw only from this share of the steps (those whose candidates' real final
    #: observation of ``branch_focus_key`` differs most between them; 1 keeps every step).
    branch_focus: float = 1.0
    #: image key whose between-candidate spread picks the steps; empty: the tactile key when the world
    #: model has one, else every image key.
    branch_focus_key: str = ""
    #: weight of the loss on what differs between one step's candidates: the MSE between predictions and
    #: targets each centred on their step's mean (what a verifier compares). Needs branch_batches "steps".
    sibling_loss_weight: float = 0.0

    def __post_init__(self) -> None:
        if not 0 <= self.branch_fraction <= 1:
            raise ValueError(f"dynamics.branch_fraction must be in [0, 1], got {self.branch_fraction}")
        if self.branch_batches not in ("windows", "steps"):
            raise ValueError(
                f"dynamics.branch_batches must be 'windows' or 'steps', got {self.branch_batches!r}"
            )
        if self.branch_steps_per_batch < 1:
            raise ValueError(
                f"dynamics.branch_steps_per_batch must be >= 1, got {self.branch_steps_per_batch}"
            )
        if not 0 < self.branch_focus <= 1:
            raise ValueError(f"dynamics.branch_focus must be in (0, 1], got {self.branch_focus}")
        if self.sibling_loss_weight < 0:
            raise ValueError(f"dynamics.sibling_loss_weight must be >= 0, got {self.sibling_loss_weight}")
        if self.branch_batches != "steps" and (self.sibling_loss_weight > 0 or self.branch_focus < 1):
            raise ValueError(
                "dynamics.sibling_loss_weight and dynamics.branch_focus compare one step's candidates: "
                "they need dynamics.branch_batches='steps'"
            )


@dataclass
class AutoencoderTrainConfig:
    """Decoder training (and trainable-encoder training): L1 + gradient + LPIPS + adaptive PatchGAN hinge."""

    steps: int = 1500
    batch_size: int = 32
    lr: float = 3e-4
    #: weight of the Sobel-gradient L1 term of the reconstruction loss.
    gradient_weight: float = 1.0
    #: extra weight of the pixels that differ from the static scene (per-pixel median of frames from all
    #: episodes) by more than ``foreground_threshold``: the arm, the objects, marks, the imprint. With 0 the
    #: loss is a plain mean, and a small decoder learns to draw the table and leave them out.
    foreground_weight: float = 0.0
    foreground_threshold: float = 0.1
    #: LPIPS weight (paper 1.0); skipped with a warning when the VGG weights are unavailable offline.
    lpips_weight: float = 0.0
    #: adversarial weight (paper 0.75, times the adaptive weight); 0 disables the discriminators.
    gan_weight: float = 0.0
    #: iteration at which the discriminators start training / the generator gets the adversarial term.
    disc_start: int = 600
    gen_adv_start: int = 800
    disc_lr: float = 3e-4
    disc_ndf: int = 64
    disc_layers: int = 3
    log_every: int = 50
    save_every: int = 500

    def __post_init__(self) -> None:
        if self.foreground_weight < 0:
            raise ValueError(f"autoencoder.foreground_weight must be >= 0, got {self.foreground_weight}")
        if not 0 < self.foreground_threshold < 1:
            raise ValueError(
                f"autoencoder.foreground_threshold must be in (0, 1) (a pixel difference), "
                f"got {self.foreground_threshold}"
            )


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


class Checkpointer:
    """``root/<step>/state.pt`` with an atomically updated ``root/last`` pointer."""

    def __init__(self, root: str | Path, keep: int = 2):
        self.root = Path(root)
        self.keep = keep

    def latest(self) -> Path | None:
        pointer = self.root / "last"
        if not pointer.is_file():
            return None
        path = self.root / pointer.read_text().strip()
        return path if (path / "state.pt").is_file() else None

    def load(self) -> dict[str, Any] | None:
        path = self.latest()
        return None if path is None else torch.load(path / "state.pt", map_location="cpu", weights_only=True)

    def save(self, step: int, state: dict[str, Any]) -> Path:
        self.root.mkdir(parents=True, exist_ok=True)
        name = f"{step:08d}"
        tmp = self.root / f".tmp-{name}"
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir()
        torch.save(state, tmp / "state.pt")
        final = self.root / name
        if final.exists():
            shutil.rmtree(final)
        os.replace(tmp, final)
        pointer_tmp = self.root / "last.tmp"
        pointer_tmp.write_text(name)
        os.replace(pointer_tmp, self.root / "last")
        done = sorted(p for p in self.root.iterdir() if p.is_dir() and p.name.isdigit())
        for old in done[: -self.keep]:
            shutil.rmtree(old, ignore_errors=True)
        return final


def split_episodes(episode_index: Tensor, num_val: int, seed: int) -> tuple[list[int], list[int]]:
    """Hold out ``num_val`` whole episodes (seeded choice) -> (train episodes, val episodes)."""
    episodes = sorted(set(episode_index.tolist()))
    if num_val >= len(episodes):
        raise ValueError(
            f"num_val_episodes={num_val} leaves no training episode (dataset has {len(episodes)})"
        )
    rng = random.Random(seed)
    val = sorted(rng.sample(episodes, num_val)) if num_val > 0 else []
    return [e for e in episodes if e not in val], val


def window_starts(frames: FrameCache, episodes: list[int], horizon: int, stride: int) -> Tensor:
    """Global frame indices s with s + horizon*stride inside the same episode (and in ``episodes``)."""
    n = frames.num_frames
    idx = torch.arange(n)
    end = idx + horizon * stride
    ok = end < n
    ep = frames.episode_index
    ok[ok.clone()] &= ep[end[ok]] == ep[idx[ok]]
    ok &= torch.isin(ep, torch.tensor(episodes, dtype=ep.dtype))
    return idx[ok]


def gather_windows(
    model: VitalWorldModel, latents: dict[str, Tensor], frames: FrameCache, starts: Tensor, horizon: int
) -> tuple[list[Tensor], Tensor, Tensor]:
    """-> tokens per key (B, k+1, P, D) float, normalised actions (B, k, F*A), normalised states (B, k+1, S)."""
    f = model.block_size
    obs_idx = starts.unsqueeze(1) + torch.arange(horizon + 1) * f  # (B, k+1)
    act_idx = starts.view(-1, 1, 1) + torch.arange(horizon).view(1, -1, 1) * f + torch.arange(f)  # (B, k, F)
    tokens = [latents[k][obs_idx].float() for k in model.image_keys]
    actions = model.normalize_actions(frames.action[act_idx]).flatten(2)  # (B, k, F*A)
    states = model.normalize_state(frames.state[obs_idx])  # (B, k+1, S)
    return tokens, actions, states


class BranchWindows(NamedTuple):
    """Windows of the complete candidate branches, in the layout of :func:`gather_windows`: tokens per
    image key (M, k+1, P, D) float16, normalised actions (M, k, F*A), normalised states (M, k+1, S), and
    ``step`` (M,): the steering step (row of the candidate set) each one branched from."""

    tokens: list[Tensor]
    actions: Tensor
    states: Tensor
    step: Tensor


@torch.no_grad()
def branch_windows(model: VitalWorldModel, branches, batch_size: int = 64) -> BranchWindows:
    """Training windows from candidate branches (:class:`~lerobot_vital.verifiers.candidates.Branches`) that
    ran to the end of their lookahead: each start, the real observation after every block of the
    candidate's executed actions, encoded as at steering time."""
    from lerobot_vital.verifiers.candidates import stored_observation

    keys = [*model.image_keys, model.state_key]
    missing = sorted(set(keys) - set(branches.keys))
    if missing:
        raise KeyError(
            f"the candidate branches lack the world model's keys {missing}; they have {branches.keys}"
        )
    s, n, length, _ = branches.actions.shape
    f = model.block_size
    if length != 2 * f:
        raise ValueError(f"branches of {length} actions: expected two blocks of {f} (the lookahead)")
    rows = np.argwhere(branches.complete)  # (M, 2) step, candidate
    if len(rows) == 0:
        raise ValueError("no candidate branch ran to the end of its lookahead")
    was_training = model.training
    model.eval()
    points = [
        {k: branches.start[k][rows[:, 0]] for k in keys},
        {k: branches.mid[k][rows[:, 0], rows[:, 1]] for k in keys},
        {k: branches.end[k][rows[:, 0], rows[:, 1]] for k in keys},
    ]
    tokens: list[list[Tensor]] = [[] for _ in model.image_keys]
    states = []
    for point in points:
        parts: list[list[Tensor]] = [[] for _ in model.image_keys]
        for lo in range(0, len(rows), batch_size):
            z = model.encode(stored_observation({k: v[lo : lo + batch_size] for k, v in point.items()}))
            for i, key in enumerate(model.image_keys):
                parts[i].append(z[key].half().cpu())
        for i, part in enumerate(parts):
            tokens[i].append(torch.cat(part))
        states.append(torch.from_numpy(point[model.state_key]).float())
    model.train(was_training)
    actions = torch.from_numpy(branches.actions[rows[:, 0], rows[:, 1]]).float()  # (M, 2F, A)
    actions = model.normalize_actions(actions).reshape(len(rows), 2, -1)
    return BranchWindows(
        [torch.stack(t, dim=1) for t in tokens],
        actions,
        model.normalize_state(torch.stack(states, dim=1)),
        torch.from_numpy(rows[:, 0]),
    )


def branch_steps(
    model: VitalWorldModel, windows: BranchWindows, focus: float = 1.0, focus_key: str = ""
) -> list[Tensor]:
    """The steering steps with at least two complete candidates, as rows of ``windows`` per step; with
    ``focus`` < 1 only that share of them whose candidates' real final tokens of ``focus_key`` (default:
    the tactile key, else every image key) spread most between them (mean per-dimension variance)."""
    keys = [focus_key] if focus_key else [model.tactile_key] if model.tactile_key else model.image_keys
    unknown = sorted(set(keys) - set(model.image_keys))
    if unknown:
        raise KeyError(
            f"dynamics.branch_focus_key {unknown} is not an image key of the world model: {model.image_keys}"
        )
    ids, counts = torch.unique(windows.step, return_counts=True)
    members = [torch.nonzero(windows.step == i).flatten() for i in ids[counts > 1]]
    if not members:
        raise ValueError("no steering step has two complete candidate branches to train on as siblings")
    if focus < 1:
        final = torch.cat([windows.tokens[model.image_keys.index(k)][:, -1].flatten(1) for k in keys], dim=1)
        spread = torch.stack([final[m].float().var(0).mean() for m in members])
        keep = max(1, round(focus * len(members)))
        members = [members[i] for i in torch.argsort(spread, descending=True)[:keep].sort().values]
    return members


class RolloutLoss(nn.Module):
    """Multi-step loss: unroll k blocks feeding predictions back; MSE at every step, all modalities + state."""

    def __init__(self, model: VitalWorldModel, state_weight: float):
        super().__init__()
        self.dynamics = model.dynamics
        self.state_weight = state_weight

    def forward(
        self,
        tokens: list[Tensor],
        actions: Tensor,
        states: Tensor,
        group: Tensor | None = None,
        sibling_weight: float = 0.0,
    ) -> tuple[Tensor, Tensor]:
        """``group`` (B,) ids of the windows that are siblings (one steering step's candidates): the loss
        adds ``sibling_weight`` times the same MSEs on predictions and targets centred on their group."""
        k = actions.shape[1]
        cur = [t[:, 0] for t in tokens]
        st = states[:, 0]
        total = tokens[0].new_zeros(())
        per_step = []
        for j in range(k):
            preds, st = self.dynamics([c.unsqueeze(1) for c in cur], actions[:, j : j + 1], st.unsqueeze(1))
            loss = sum(F.mse_loss(p, t[:, j + 1]) for p, t in zip(preds, tokens, strict=True))
            loss = loss + self.state_weight * F.mse_loss(st, states[:, j + 1])
            if group is not None and sibling_weight > 0:
                # centring is linear: the centred prediction's error is the centred error
                centred = sum(
                    within_group(p - t[:, j + 1], group).pow(2).mean()
                    for p, t in zip(preds, tokens, strict=True)
                )
                centred = (
                    centred + self.state_weight * within_group(st - states[:, j + 1], group).pow(2).mean()
                )
                loss = loss + sibling_weight * centred
            per_step.append(loss.detach())
            total = total + loss
            cur = preds
        return total / k, torch.stack(per_step)


def _make_accelerator(amp: bool):
    from accelerate import Accelerator

    cuda = torch.cuda.is_available()
    return Accelerator(mixed_precision="fp16" if (amp and cuda) else "no", cpu=not cuda)


def train_dynamics(
    model: VitalWorldModel,
    latents: dict[str, Tensor],
    frames: FrameCache,
    train_episodes: list[int],
    config: DynamicsTrainConfig,
    checkpoint_dir: str | Path,
    seed: int = 42,
    amp: bool = True,
    accelerator=None,
    wandb_run=None,
    val_fn=None,
    stop_at: int | None = None,
    branches: BranchWindows | None = None,
) -> list[float]:
    """Train ``model.dynamics`` on cached latents; resumes from ``checkpoint_dir`` if it holds a checkpoint.

    ``stop_at`` ends this call after that step (saving a checkpoint), as a time-limited job would.
    ``branches`` (:func:`branch_windows`): a ``config.branch_fraction`` of the steps trains on them, as
    single windows or whole steering steps (``config.branch_batches``).
    Returns the per-step training losses of this call.
    """
    accelerator = accelerator or _make_accelerator(amp)
    groups = model.dynamics.parameter_groups()
    optimizer = torch.optim.AdamW(
        [
            {"params": groups["transformer"], "lr": config.lr_transformer},
            {"params": groups["action_and_pos"], "lr": config.lr_action_and_pos},
            {"params": groups["proj_and_heads"], "lr": config.lr_proj_and_heads},
        ],
        weight_decay=config.weight_decay,
    )
    loss_module = RolloutLoss(model, config.state_loss_weight)
    ckpt = Checkpointer(checkpoint_dir)
    start = 0
    state = ckpt.load()
    if state is not None:
        model.dynamics.load_state_dict(state["dynamics"])
        optimizer.load_state_dict(state["optimizer"])
        start = int(state["step"])
        logger.info("resumed dynamics training from step %d (%s)", start, ckpt.latest())
    loss_module, optimizer = accelerator.prepare(loss_module, optimizer)
    noiser = ActionNoiser(config.noise_timesteps, p=config.noise_p) if config.action_noise else None
    starts_by_k = {
        k: window_starts(frames, train_episodes, k, model.block_size) for k in config.rollout_horizons
    }
    for k, s in starts_by_k.items():
        if len(s) == 0:
            raise ValueError(
                f"no training window of {k} blocks x {model.block_size} frames fits in the training episodes; "
                "lower dynamics.rollout_horizons or block_size"
            )
    sibling_steps = None
    if branches is not None and config.branch_batches == "steps":
        sibling_steps = branch_steps(model, branches, config.branch_focus, config.branch_focus_key)
        logger.info("branch batches: %d steering steps of siblings", len(sibling_steps))
    rank = accelerator.process_index
    losses: list[float] = []
    model.dynamics.train()
    bar = tqdm(
        range(start, config.steps),
        desc="dynamics",
        initial=start,
        total=config.steps,
        disable=not accelerator.is_main_process,
    )
    for step in bar:
        if stop_at is not None and step >= stop_at:
            break
        torch.manual_seed(seed * 1_000_003 + step * 97 + rank)  # dropout, reproducible across resumes
        gen = torch.Generator().manual_seed(seed * 7_919 + step * 31 + rank)
        on_branches = branches is not None and float(torch.rand((), generator=gen)) < config.branch_fraction
        group = None
        if on_branches:
            if sibling_steps is None:
                rows = torch.randint(len(branches.step), (config.batch_size,), generator=gen)
            else:
                pick = torch.randint(len(sibling_steps), (config.branch_steps_per_batch,), generator=gen)
                rows = torch.cat([sibling_steps[int(i)] for i in pick])
                # the same step drawn twice is two groups: its copies are compared within themselves
                group = torch.cat([torch.full((len(sibling_steps[int(i)]),), j) for j, i in enumerate(pick)])
            tokens, actions, states = (
                [t[rows].float() for t in branches.tokens],
                branches.actions[rows],
                branches.states[rows],
            )
            k = actions.shape[1]
        else:
            k = config.rollout_horizons[int(torch.randint(len(config.rollout_horizons), (1,), generator=gen))]
            pool = starts_by_k[k]
            starts = pool[torch.randint(len(pool), (config.batch_size,), generator=gen)]
            tokens, actions, states = gather_windows(model, latents, frames, starts, k)
        if noiser is not None:
            mask_prob = config.max_mask_prob * step / max(1, config.steps - 1)
            actions = noiser(actions, mask_prob, gen)
        dev = accelerator.device
        with accelerator.autocast():
            loss, per_step = loss_module(
                [t.to(dev) for t in tokens],
                actions.to(dev),
                states.to(dev),
                None if group is None else group.to(dev),
                config.sibling_loss_weight,
            )
        optimizer.zero_grad(set_to_none=True)
        accelerator.backward(loss)
        if config.grad_clip > 0:
            accelerator.clip_grad_norm_(model.dynamics.parameters(), config.grad_clip)
        optimizer.step()
        losses.append(float(loss))
        if accelerator.is_main_process and (step + 1) % config.log_every == 0:
            bar.set_postfix(loss=f"{np.mean(losses[-config.log_every :]):.4f}", k=k)
            if wandb_run is not None:
                wandb_run.log({"dynamics/loss": float(loss), "dynamics/k": k}, step=step + 1)
        if val_fn is not None and config.val_every and (step + 1) % config.val_every == 0:
            model.dynamics.eval()
            metrics = val_fn()
            model.dynamics.train()
            logger.info("step %d held-out: %s", step + 1, metrics)
            if wandb_run is not None:
                wandb_run.log({f"val/{k_}": v for k_, v in metrics.items()}, step=step + 1)
        last = step + 1 == config.steps or (stop_at is not None and step + 1 == stop_at)
        if ((step + 1) % config.save_every == 0 or last) and accelerator.is_main_process:
            ckpt.save(
                step + 1,
                {
                    "dynamics": accelerator.unwrap_model(loss_module).dynamics.state_dict(),
                    "optimizer": optimizer.state_dict()
                    if not hasattr(optimizer, "optimizer")
                    else optimizer.optimizer.state_dict(),
                    "step": step + 1,
                },
            )
    model.dynamics.eval()
    return losses


def train_autoencoder(
    model: VitalWorldModel,
    frames: FrameCache,
    train_episodes: list[int],
    config: AutoencoderTrainConfig,
    checkpoint_dir: str | Path,
    latents: dict[str, Tensor] | None = None,
    seed: int = 42,
    accelerator=None,
    wandb_run=None,
) -> list[float]:
    """Train the decoders, and the encoders that are trainable, on cached frames.

    Frozen (pretrained) encoders read their tokens from ``latents`` (the latent cache) when given.
    """
    accelerator = accelerator or _make_accelerator(False)
    dev = accelerator.device
    modules = nn.ModuleDict()
    for name in ("rgb_encoder", "tactile_encoder"):
        enc = getattr(model, name)
        if enc is not None and enc.trainable and not enc.config.pretrained_path:
            modules[name] = enc
    for name in ("rgb_decoder", "tactile_decoder"):
        if getattr(model, name) is not None:
            modules[name] = getattr(model, name)
    optimizer = torch.optim.AdamW(modules.parameters(), lr=config.lr)
    discs = (
        nn.ModuleList(PatchDiscriminator(config.disc_ndf, config.disc_layers) for _ in model.image_keys)
        if config.gan_weight > 0
        else None
    )
    disc_opt = (
        torch.optim.AdamW(discs.parameters(), lr=config.disc_lr, betas=(0.5, 0.9))
        if discs is not None
        else None
    )
    lpips = OptionalLPIPS() if config.lpips_weight > 0 else None
    ckpt = Checkpointer(checkpoint_dir)
    start = 0
    state = ckpt.load()
    if state is not None:
        modules.load_state_dict(state["modules"])
        optimizer.load_state_dict(state["optimizer"])
        if discs is not None and "discs" in state:
            discs.load_state_dict(state["discs"])
            disc_opt.load_state_dict(state["disc_opt"])
        start = int(state["step"])
    modules.to(dev)
    if discs is not None:
        discs.to(dev)
    if lpips is not None:
        lpips.to(dev)
    pool = torch.nonzero(torch.isin(frames.episode_index, torch.tensor(train_episodes))).squeeze(1)
    losses: list[float] = []
    modules.train()
    bar = tqdm(
        range(start, config.steps),
        desc="autoencoder",
        initial=start,
        total=config.steps,
        disable=not accelerator.is_main_process,
    )
    for step in bar:
        torch.manual_seed(seed * 1_000_003 + step * 89)
        gen = torch.Generator().manual_seed(seed * 104_729 + step * 13)
        idx = pool[torch.randint(len(pool), (config.batch_size,), generator=gen)]
        total = torch.zeros((), device=dev)
        fakes, reals = [], []
        for key in model.image_keys:
            target = frames.images(key, idx).to(dev)  # (B, 3, S, S)
            enc = model.encoder_for(key)
            if latents is not None and not enc.trainable:
                z = latents[key][idx].float().to(dev)
            else:
                with torch.set_grad_enabled(enc.trainable):
                    if key == model.tactile_key and enc.num_frames > 1:
                        x = frames.images(key, frames.window_index(idx, enc.num_frames)).to(dev)
                    else:
                        x = target
                    bg = (
                        frames.images(key, frames.episode_start[idx]).to(dev) if enc.uses_background else None
                    )
                    z = model.encode_key(key, x, bg)
            pred = model.decoder_for(key)(z)
            weight = None
            if config.foreground_weight > 0:
                fg = foreground_mask(target, frames.background(key).to(dev), config.foreground_threshold)
                weight = 1.0 + config.foreground_weight * fg
            if pred.shape[-2:] != target.shape[-2:]:
                target = F.interpolate(target, size=pred.shape[-2:], mode="bilinear", align_corners=False)
                if weight is not None:
                    weight = F.interpolate(weight, size=pred.shape[-2:], mode="nearest")
            rec = reconstruction_loss(pred, target, config.gradient_weight, weight)
            if lpips is not None and lpips.available:
                rec = rec + config.lpips_weight * lpips(pred, target).mean()
            total = total + rec
            fakes.append(pred)
            reals.append(target)
            if discs is not None and step >= config.gen_adv_start:
                gan = -discs[model.image_keys.index(key)](pred).mean()
                w = adaptive_gan_weight(rec, gan, model.decoder_for(key).last_layer_weight)
                total = total + config.gan_weight * w * gan
        optimizer.zero_grad(set_to_none=True)
        total.backward()
        optimizer.step()
        if discs is not None and step >= config.disc_start:
            d_loss = sum(
                hinge_d_loss(d(r), d(f.detach())) for d, r, f in zip(discs, reals, fakes, strict=True)
            )
            disc_opt.zero_grad(set_to_none=True)
            d_loss.backward()
            disc_opt.step()
        losses.append(float(total.detach()))
        if (step + 1) % config.log_every == 0:
            bar.set_postfix(loss=f"{np.mean(losses[-config.log_every :]):.4f}")
            if wandb_run is not None:
                wandb_run.log({"autoencoder/loss": float(total)}, step=step + 1)
        if (step + 1) % config.save_every == 0 or step + 1 == config.steps:
            state = {"modules": modules.state_dict(), "optimizer": optimizer.state_dict(), "step": step + 1}
            if discs is not None:
                state.update(discs=discs.state_dict(), disc_opt=disc_opt.state_dict())
            ckpt.save(step + 1, state)
    modules.eval()
    return losses
