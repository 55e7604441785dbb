"""Zero-shot visual verifiers: CLIP image-text similarity and ROBOMETER.

Both implement :class:`~lerobot_vital.steering.interfaces.VisualVerifier`: ``score(frames, text)`` takes all
N candidate frames (N, 3, H, W) in [0, 1] and returns (N,) in [0, 1] from one batched forward pass.
"""

from __future__ import annotations

import collections
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from lerobot_vital.steering.interfaces import VisualVerifier
from lerobot_vital.verifiers.base import PretrainedVerifierMixin, VerifierConfig
from lerobot_vital.verifiers.candidates import frames_uint8
from lerobot_vital.verifiers.task_texts import GOAL_GROUPS, rival_texts
from lerobot_vital.verifiers.text_encoders import create_open_clip

OPENAI_CLIP_MEAN = (0.48145466, 0.4578275, 0.40821073)
OPENAI_CLIP_STD = (0.26862954, 0.26130258, 0.27577711)


# ----------------------------------------------------------------------------------------------- CLIP
@VerifierConfig.register_subclass("clip")
@dataclass
class ClipVisualConfig(VerifierConfig):
    """CLIP image-text similarity mapped to [0, 1].

    Args:
        model_name: open_clip architecture (``ViT-B-16``) or ``hf-hub:<repo>``.
        pretrained: open_clip pretrained tag or local checkpoint file; None = random init (tests).
        model_config_dir: folder of extra open_clip architecture JSONs to register (custom / tiny models).
        score_mode: "softmax": probability of the text against its rival goals (``goal_groups``) at CLIP's
            logit scale, "sigmoid": sigmoid((cos - sigmoid_center) * sigmoid_scale); "auto": softmax when the
            text has rivals, else sigmoid.
        sigmoid_center: cosine mapped to 0.5 in sigmoid mode (CLIP cosines of matching pairs sit near 0.3).
        sigmoid_scale: slope of the sigmoid mode.
        goal_groups: mutually exclusive objectives used as contrast texts in softmax mode.
        save_frozen: also write the CLIP weights into model.safetensors (needed for random-init models).
    """

    model_name: str = "ViT-B-16"
    pretrained: str | None = "datacomp_xl_s13b_b90k"
    model_config_dir: str | None = None
    score_mode: str = "auto"
    sigmoid_center: float = 0.25
    sigmoid_scale: float = 20.0
    goal_groups: list[list[str]] = field(default_factory=lambda: [list(g) for g in GOAL_GROUPS])
    save_frozen: bool = False

    def __post_init__(self) -> None:
        if self.score_mode not in {"auto", "softmax", "sigmoid"}:
            raise ValueError(f"score_mode must be 'auto', 'softmax' or 'sigmoid', got {self.score_mode!r}")


class ClipVisualVerifier(PretrainedVerifierMixin, VisualVerifier):
    """Frames -> CLIP image embeddings (one batch), cosine with the cached text embedding -> [0, 1]."""

    config_class = ClipVisualConfig
    _frozen_prefixes = ("clip.",)

    def __init__(self, config: ClipVisualConfig) -> None:
        super().__init__()
        self.config = config
        self.clip, self.tokenizer = create_open_clip(
            config.model_name, config.pretrained, config.model_config_dir
        )
        size = self.clip.visual.image_size
        self.image_size = tuple(size) if isinstance(size, (tuple, list)) else (size, size)
        self.register_buffer("mean", torch.tensor(OPENAI_CLIP_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(OPENAI_CLIP_STD).view(1, 3, 1, 1), persistent=False)
        self._text_cache: dict[str, Tensor] = {}

    @torch.no_grad()
    def embed_texts(self, texts: list[str]) -> Tensor:
        new = [t for t in dict.fromkeys(texts) if t not in self._text_cache]
        if new:
            tokens = self.tokenizer(new).to(self.mean.device)
            for t, emb in zip(
                new, nn.functional.normalize(self.clip.encode_text(tokens).float(), dim=-1), strict=True
            ):
                self._text_cache[t] = emb
        return torch.stack([self._text_cache[t] for t in texts])

    @torch.no_grad()
    def embed_images(self, frames: Tensor) -> Tensor:
        """(B, 3, H, W) in [0, 1] -> (B, E) unit vectors."""
        if frames.ndim != 4 or frames.shape[1] != 3:
            raise ValueError(f"frames must be (B, 3, H, W), got {tuple(frames.shape)}")
        x = frames.to(self.mean.device, torch.float32)
        x = nn.functional.interpolate(x, size=self.image_size, mode="bicubic", align_corners=False).clamp(
            0, 1
        )
        x = (x - self.mean) / self.std
        return nn.functional.normalize(self.clip.encode_image(x).float(), dim=-1)

    @torch.no_grad()
    def score(self, frames: Tensor, text: str) -> Tensor:
        img = self.embed_images(frames)  # (B, E)
        rivals = rival_texts(text, self.config.goal_groups)
        mode = self.config.score_mode
        if mode == "auto":
            mode = "softmax" if rivals else "sigmoid"
        if mode == "softmax":
            if not rivals:
                raise ValueError(f"score_mode='softmax' needs rival texts for {text!r} in goal_groups")
            txt = self.embed_texts([text, *rivals])  # (1 + R, E)
            logits = self.clip.logit_scale.exp() * img @ txt.T
            return logits.softmax(-1)[:, 0]
        cos = img @ self.embed_texts([text])[0]
        return torch.sigmoid((cos - self.config.sigmoid_center) * self.config.sigmoid_scale)


# ----------------------------------------------------------------------------------------------- ROBOMETER
@VerifierConfig.register_subclass("robometer")
@dataclass
class RobometerVerifierConfig(VerifierConfig):
    """ROBOMETER (``lerobot.rewards.robometer``) adapted for steering.

    Each candidate is scored as the last frame of a sequence [context..., candidate], where the context is a
    sliding window of the most recent real frames (``observe``), cleared by ``reset`` and whenever the text
    changes (a fresh context per phase). All N sequences share the prompt and context and go through the
    Qwen-VL processor and the model in one batch.

    Args:
        pretrained_path: ROBOMETER checkpoint (Hub id or directory of a saved ``RobometerRewardModel``).
        base_model_id: where the Qwen-VL processor (tokenizer, image processor) comes from.
        context_frames: real frames kept as context (ROBOMETER reads at most 8 frames: 7 + the candidate).
        context_stride: keep every k-th observed frame in the window (covers a longer history).
        reward_output: "progress" (expected value of the progress bins) or "success" (probability).
        torch_dtype: dtype of the backbone.
        device: device of the model; None = auto.
        vlm_config: serialised backbone config; when set, nothing is fetched to build the architecture.
        max_length: processor max length.
        save_frozen: also write the ROBOMETER weights into model.safetensors (only sensible for small models).
    """

    pretrained_path: str = "lerobot/Robometer-4B"
    base_model_id: str = "Qwen/Qwen3-VL-4B-Instruct"
    context_frames: int = 7
    context_stride: int = 1
    reward_output: str = "progress"
    torch_dtype: str = "bfloat16"
    device: str | None = None
    vlm_config: dict[str, Any] = field(default_factory=dict)
    max_length: int = 4096
    save_frozen: bool = False

    def __post_init__(self) -> None:
        if self.context_frames < 0:
            raise ValueError(f"context_frames must be >= 0, got {self.context_frames}")
        if self.context_stride < 1:
            raise ValueError(f"context_stride must be >= 1, got {self.context_stride}")
        if self.reward_output not in {"progress", "success"}:
            raise ValueError(f"reward_output must be 'progress' or 'success', got {self.reward_output!r}")


def _frames_uint8(frames: Tensor) -> np.ndarray:
    """(T, 3, H, W) float in [0, 1] -> (T, H, W, 3) uint8."""
    return frames_uint8(frames.detach().float()).transpose(0, 2, 3, 1)


class RobometerVisualVerifier(PretrainedVerifierMixin, VisualVerifier):
    """Batched, context-windowed ROBOMETER progress of N candidate frames."""

    config_class = RobometerVerifierConfig
    _frozen_prefixes = ("reward_model.",)
    #: scored step by step with ``observe`` between steps (evaluation uses this to replay the context)
    uses_context = True

    def __init__(
        self, config: RobometerVerifierConfig, reward_model: nn.Module | None = None, encoder: Any = None
    ) -> None:
        super().__init__()
        from lerobot.rewards.robometer.configuration_robometer import RobometerConfig
        from lerobot.rewards.robometer.modeling_robometer import RobometerRewardModel
        from lerobot.rewards.robometer.processor_robometer import RobometerEncoderProcessorStep

        self.config = config
        max_frames = config.context_frames + 1
        if reward_model is None:
            kwargs: dict[str, Any] = {
                "pretrained_path": config.pretrained_path,
                "base_model_id": config.base_model_id,
                "max_frames": max_frames,
                "reward_output": config.reward_output,
                "torch_dtype": config.torch_dtype,
                "device": config.device,
            }
            if config.vlm_config:
                rm_config = RobometerConfig(vlm_config=dict(config.vlm_config), **kwargs)
                reward_model = RobometerRewardModel(rm_config)
            else:
                reward_model = RobometerRewardModel.from_pretrained(config.pretrained_path)
                reward_model.config.max_frames = max_frames
                reward_model.config.reward_output = config.reward_output
        self.reward_model = reward_model.eval()
        self.encoder = encoder or RobometerEncoderProcessorStep(
            base_model_id=config.base_model_id, max_frames=max_frames, max_length=config.max_length
        )
        self._window: collections.deque[Tensor] = collections.deque(
            maxlen=config.context_frames * config.context_stride
        )
        self._text: str | None = None
        self.num_forward_calls = 0

    def observe(self, frame: Tensor) -> None:
        if frame.ndim != 3 or frame.shape[0] != 3:
            raise ValueError(f"observe expects one frame (3, H, W), got {tuple(frame.shape)}")
        if self._window.maxlen:
            self._window.append(frame.detach().float().cpu())

    def reset(self) -> None:
        self._window.clear()
        self._text = None

    def context(self) -> list[Tensor]:
        """The context frames in order, newest last, ``context_stride`` apart."""
        frames = list(self._window)[::-1][:: self.config.context_stride][::-1]
        return frames[-self.config.context_frames :] if self.config.context_frames else []

    @torch.no_grad()
    def score(self, frames: Tensor, text: str) -> Tensor:
        from lerobot.rewards.robometer.modeling_robometer import ROBOMETER_FEATURE_PREFIX

        if frames.ndim != 4 or frames.shape[1] != 3:
            raise ValueError(f"frames must be (B, 3, H, W), got {tuple(frames.shape)}")
        if self._text is not None and text != self._text:
            self._window.clear()  # a new phase objective starts with a fresh context
        self._text = text
        ctx = self.context()
        ctx_np = None
        if ctx:
            ctx_t = torch.stack(ctx)  # (C, 3, h, w); real frames may differ in size from decoded candidates
            if ctx_t.shape[-2:] != frames.shape[-2:]:
                ctx_t = nn.functional.interpolate(
                    ctx_t, size=frames.shape[-2:], mode="bilinear", antialias=True
                )
            ctx_np = _frames_uint8(ctx_t)
        cand = _frames_uint8(frames.cpu())
        samples = []
        for i in range(frames.shape[0]):
            seq = cand[i : i + 1] if ctx_np is None else np.concatenate([ctx_np, cand[i : i + 1]])
            samples.append((seq, text))
        encoded = self.encoder.encode_samples(samples)  # one processor call for the N sequences
        batch = {f"{ROBOMETER_FEATURE_PREFIX}{k}": v for k, v in encoded.items()}
        self.num_forward_calls += 1
        rewards = self.reward_model.compute_reward(batch)  # (N,) one forward
        return rewards.float().clamp(0, 1).to(frames.device)
