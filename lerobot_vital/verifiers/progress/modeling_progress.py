"""Text-conditioned progress / success reward model on LeRobot's ``PreTrainedRewardModel`` API.

It is also a :class:`~lerobot_vital.steering.interfaces.VisualVerifier`: ``score(frames, text)`` scores all
candidate frames against one objective in one forward pass.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import torch
from huggingface_hub.constants import SAFETENSORS_SINGLE_FILE
from lerobot.rewards.pretrained import PreTrainedRewardModel
from safetensors.torch import load_file, save_file
from torch import Tensor, nn

from lerobot_vital.steering.interfaces import VisualVerifier
from lerobot_vital.verifiers.progress.configuration_progress import VitalProgressConfig
from lerobot_vital.verifiers.task_texts import rival_texts
from lerobot_vital.verifiers.text_encoders import CentredTextConditioning, SentenceTextEncoder

logger = logging.getLogger(__name__)

PROGRESS_LABEL = "label.progress"
VISUAL_SUCCESS_LABEL = "label.visual_success"


def augment_frames(
    frames: Tensor, config: VitalProgressConfig, generator: torch.Generator | None = None
) -> Tensor:
    """Blur, noise, brightness/contrast jitter and a small shift: (B, 3, H, W) in [0, 1] -> same."""
    b, _, h, w = frames.shape
    dev = frames.device

    def rand(*shape: int) -> Tensor:
        return torch.rand(*shape, generator=generator, device="cpu").to(dev)

    out = frames
    if config.blur_prob > 0 and config.blur_sigma_max > 0:
        sigma = rand(b) * config.blur_sigma_max + 1e-3  # (B,)
        radius = max(1, int(round(2 * config.blur_sigma_max)))
        x = torch.arange(-radius, radius + 1, device=dev, dtype=frames.dtype)
        kernel = torch.exp(-(x[None] ** 2) / (2 * sigma[:, None] ** 2))
        kernel = kernel / kernel.sum(-1, keepdim=True)  # (B, K)
        padded = nn.functional.pad(out, (radius, radius, radius, radius), mode="replicate")
        k_h = kernel.repeat_interleave(3, 0)[:, None, None, :]  # (3B, 1, 1, K)
        k_v = kernel.repeat_interleave(3, 0)[:, None, :, None]
        blurred = nn.functional.conv2d(padded.reshape(1, 3 * b, *padded.shape[-2:]), k_h, groups=3 * b)
        blurred = nn.functional.conv2d(blurred, k_v, groups=3 * b).reshape(b, 3, h, w)
        apply = (rand(b) < config.blur_prob).view(b, 1, 1, 1)
        out = torch.where(apply, blurred, out)
    if config.jitter > 0:
        brightness = 1 + (rand(b, 1, 1, 1) * 2 - 1) * config.jitter
        contrast = 1 + (rand(b, 1, 1, 1) * 2 - 1) * config.jitter
        mean = out.mean(dim=(1, 2, 3), keepdim=True)
        out = (out - mean) * contrast + mean * brightness
    if config.noise_std_max > 0:
        std = rand(b, 1, 1, 1) * config.noise_std_max
        out = out + std * torch.randn(out.shape, generator=generator).to(dev)
    if config.shift_pixels > 0:
        s = config.shift_pixels
        padded = nn.functional.pad(out, (s, s, s, s), mode="replicate")
        dx, dy = (int(v) for v in torch.randint(0, 2 * s + 1, (2,), generator=generator))
        out = padded[..., dy : dy + h, dx : dx + w]
    return out.clamp(0.0, 1.0)


class FiLMConvStage(nn.Module):
    """Stride-2 conv, GroupNorm, FiLM from the text embedding, SiLU, then a residual 3x3 conv."""

    def __init__(self, in_ch: int, out_ch: int, text_dim: int) -> None:
        super().__init__()
        self.down = nn.Conv2d(in_ch, out_ch, 4, stride=2, padding=1)
        self.norm = nn.GroupNorm(min(8, out_ch), out_ch)
        self.film = nn.Linear(text_dim, 2 * out_ch)
        self.res = nn.Sequential(
            nn.Conv2d(out_ch, out_ch, 3, padding=1), nn.GroupNorm(min(8, out_ch), out_ch), nn.SiLU()
        )
        nn.init.zeros_(self.film.weight)
        nn.init.zeros_(self.film.bias)

    def forward(self, x: Tensor, text: Tensor) -> Tensor:
        gamma, beta = self.film(text)[:, :, None, None].chunk(2, dim=1)  # (B, C, 1, 1) each
        x = nn.functional.silu(self.norm(self.down(x)) * (1 + gamma) + beta)
        return x + self.res(x)


class ProgressNet(nn.Module):
    """(B, 3, S, S) frames and (B, E) text embeddings -> (B, 2) logits: progress, success."""

    def __init__(self, config: VitalProgressConfig) -> None:
        super().__init__()
        chans = (3, *config.channels)
        self.stages = nn.ModuleList(
            FiLMConvStage(chans[i], chans[i + 1], config.text_dim) for i in range(len(config.channels))
        )
        self.text_proj = nn.Sequential(nn.Linear(config.text_dim, config.hidden_dim), nn.SiLU())
        self.head = nn.Sequential(
            nn.Linear(chans[-1] + config.hidden_dim, config.hidden_dim),
            nn.SiLU(),
            nn.Dropout(config.dropout),
            nn.Linear(config.hidden_dim, 2),
        )
        self.register_buffer("pixel_mean", torch.tensor([0.5, 0.5, 0.5]).view(1, 3, 1, 1), persistent=False)

    def forward(self, frames: Tensor, text_emb: Tensor) -> Tensor:
        x = (frames - self.pixel_mean) / 0.25
        for stage in self.stages:
            x = stage(x, text_emb)
        pooled = x.mean(dim=(2, 3))  # (B, C)
        return self.head(torch.cat([pooled, self.text_proj(text_emb)], dim=-1))


class VitalProgressRewardModel(CentredTextConditioning, PreTrainedRewardModel, VisualVerifier):
    """Predicts progress toward (and success at) a text objective from one camera frame."""

    name = "vital_progress"
    config_class = VitalProgressConfig

    def __init__(
        self, config: VitalProgressConfig, text_encoder: SentenceTextEncoder | None = None, **kwargs: Any
    ) -> None:
        super().__init__(config)
        self.config = config
        self.text_encoder = text_encoder or SentenceTextEncoder(config.text_encoder_path)
        if self.text_encoder.dim != config.text_dim:
            raise ValueError(
                f"text_dim={config.text_dim} but the text encoder embeds to {self.text_encoder.dim}"
            )
        self.net = ProgressNet(config)
        # Mean embedding of the training objectives: objectives of one benchmark differ in a word or two, so
        # their sentence embeddings are close; conditioning on the centred, renormalised embedding makes
        # those differences as large as the embeddings themselves. Zero = no centring.
        self.register_buffer("text_center", torch.zeros(config.text_dim))
        self._text_cache: dict[str, Tensor] = {}

    def _texts(self, task: Any, batch_size: int) -> list[str]:
        if isinstance(task, str):
            return [task] * batch_size
        task = list(task)
        if len(task) == 1:
            return task * batch_size
        if len(task) != batch_size:
            raise ValueError(f"{self.config.task_key!r}: expected 1 or {batch_size} texts, got {len(task)}")
        return task

    def _prepare(self, frames: Tensor) -> Tensor:
        if frames.ndim != 4 or frames.shape[1] != 3:
            raise ValueError(
                f"{self.config.image_key!r}: expected (B, 3, H, W) frames, got {tuple(frames.shape)}"
            )
        frames = frames.to(next(self.net.parameters()).device, torch.float32)
        if frames.max() > 1.5:  # uint8 range
            frames = frames / 255.0
        size = self.config.image_size
        if frames.shape[-2:] != (size, size):
            frames = nn.functional.interpolate(
                frames, size=(size, size), mode="bilinear", align_corners=False, antialias=True
            )
        return frames

    def logits(self, frames: Tensor, texts: list[str]) -> Tensor:
        """(B, 3, H, W), B texts -> (B, 2) logits (progress, success)."""
        return self.net(self._prepare(frames), self.embed_texts(texts))

    # ----- LeRobot reward API -----
    def compute_reward(self, batch: dict[str, Tensor]) -> Tensor:
        if self.config.image_key not in batch:
            raise KeyError(f"batch has no {self.config.image_key!r} (image_key); keys: {sorted(batch)}")
        if self.config.task_key not in batch:
            raise KeyError(f"batch has no {self.config.task_key!r} (task_key)")
        frames = batch[self.config.image_key]
        texts = self._texts(batch[self.config.task_key], frames.shape[0])
        with torch.no_grad():
            logits = self.logits(frames, texts)
        column = 0 if self.config.reward_output == "progress" else 1
        return torch.sigmoid(logits[:, column])

    def forward(self, batch: dict[str, Any]) -> tuple[Tensor, dict[str, Any]]:
        """LeRobot training step: own-goal targets from ``label.progress``, rival goals of ``goal_groups`` as
        negatives weighted by ``label.visual_success`` (or by the progress target when absent)."""
        frames = batch[self.config.image_key]
        if PROGRESS_LABEL not in batch:
            raise KeyError(f"training batch needs {PROGRESS_LABEL!r} (B, 1)")
        b = frames.shape[0]
        texts = self._texts(batch[self.config.task_key], b)
        target = batch[PROGRESS_LABEL].reshape(b).float().cpu().clamp(0, 1)
        if VISUAL_SUCCESS_LABEL in batch:
            rival_weight = batch[VISUAL_SUCCESS_LABEL].reshape(b).float().cpu()
        else:
            rival_weight = target
        idx, all_texts, targets, weights = list(range(b)), list(texts), [target], [torch.ones(b)]
        for i, text in enumerate(texts):
            for rival in rival_texts(text, self.config.goal_groups):
                idx.append(i)
                all_texts.append(rival)
                targets.append(torch.zeros(1))
                weights.append(self.config.negative_weight * rival_weight[i : i + 1])
        return self.loss_on_samples(frames[idx], all_texts, torch.cat(targets), torch.cat(weights))

    def _training_logits(self, frames: Tensor, texts: list[str]) -> Tensor:
        """:meth:`logits`, with the augmentations when training."""
        frames = self._prepare(frames)
        if self.training and self.config.augment:
            frames = augment_frames(frames, self.config)
        return self.net(frames, self.embed_texts(texts))

    def loss_on_samples(
        self, frames: Tensor, texts: list[str], targets: Tensor, weights: Tensor | None = None
    ) -> tuple[Tensor, dict[str, Any]]:
        """Weighted BCE of (frame, text) samples: progress logit -> target in [0, 1], success logit ->
        target >= success_threshold. frames (N, 3, H, W), N texts, targets (N,), weights (N,)."""
        device = next(self.net.parameters()).device
        targets = targets.to(device, torch.float32).clamp(0, 1)
        weights = torch.ones_like(targets) if weights is None else weights.to(device, torch.float32)
        logits = self._training_logits(frames, texts)  # (N, 2)
        success = (targets >= self.config.success_threshold).float()
        bce = nn.functional.binary_cross_entropy_with_logits
        per_sample = bce(logits[:, 0], targets, reduction="none") + 0.5 * bce(
            logits[:, 1], success, reduction="none"
        )
        loss = (per_sample * weights).sum() / weights.sum().clamp_min(1e-6)
        with torch.no_grad():
            mae = ((torch.sigmoid(logits[:, 0]) - targets).abs() * weights).sum() / weights.sum().clamp_min(
                1e-6
            )
        return loss, {"loss": loss.item(), "progress_mae": mae.item()}

    def ranking_loss_on_sets(
        self, frames: Tensor, texts: list[str], progress: Tensor, margin: float = 0.01
    ) -> tuple[Tensor, dict[str, Any]]:
        """Pairwise logistic (RankNet) loss over sibling candidates: within each set, every pair whose real
        progress differs by more than ``margin`` should be ordered the same by the progress logit.
        frames (M, N, 3, H, W), M texts (the sets' visual objectives), progress (M, N)."""
        m, n = progress.shape
        if frames.shape[:2] != (m, n):
            raise ValueError(f"frames {tuple(frames.shape)} do not match progress {tuple(progress.shape)}")
        flat = frames.reshape(m * n, *frames.shape[2:])
        logit = self._training_logits(flat, [t for t in texts for _ in range(n)])[:, 0].reshape(m, n)
        progress = progress.to(logit.device, torch.float32)
        better = (progress[:, :, None] - progress[:, None, :]) > margin  # (M, N, N): i made more than j
        diff = logit[:, :, None] - logit[:, None, :]
        if not bool(better.any()):
            zero = logit.sum() * 0.0
            return zero, {"ranking_loss": 0.0, "pair_accuracy": float("nan")}
        loss = nn.functional.softplus(-diff[better]).mean()
        accuracy = (diff[better] > 0).float().mean()
        return loss, {"ranking_loss": loss.item(), "pair_accuracy": accuracy.item()}

    def get_optim_params(self) -> list[nn.Parameter]:
        return list(self.net.parameters())

    # ----- VisualVerifier -----
    def score(self, frames: Tensor, text: str) -> Tensor:
        """frames: (B, 3, H, W) in [0, 1], all candidates -> (B,) in [0, 1] in one forward pass."""
        return self.compute_reward({self.config.image_key: frames, self.config.task_key: text})

    # ----- saving without the frozen text encoder -----
    def _save_pretrained(self, save_directory: Path) -> None:
        self.config._save_pretrained(save_directory)
        state = {
            k: v.detach().contiguous()
            for k, v in self.state_dict().items()
            if self.config.save_frozen or not k.startswith("text_encoder.")
        }
        save_file(state, str(save_directory / SAFETENSORS_SINGLE_FILE), metadata={"format": "pt"})

    @classmethod
    def _load_as_safetensor(
        cls, model: VitalProgressRewardModel, model_file: str, map_location: str, strict: bool
    ) -> VitalProgressRewardModel:
        state = load_file(model_file, device=map_location)
        missing, unexpected = model.load_state_dict(state, strict=False)
        missing = [k for k in missing if not k.startswith("text_encoder.")]
        if missing or unexpected:
            raise RuntimeError(f"{model_file}: missing keys {missing[:8]}, unexpected keys {unexpected[:8]}")
        return model
