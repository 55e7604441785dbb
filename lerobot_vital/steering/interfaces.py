"""The small interfaces the steering code needs from a world model and from verifiers.

Steering only ever talks to these three abstract classes; the concrete models (``lerobot_vital.world_model``,
``lerobot_vital.verifiers``) implement them. Conventions shared by every implementation:

* Observation dicts use LeRobot feature keys: ``observation.images.<cam>`` -> (B, 3, H, W) float in [0, 1]
  (a tactile key may also carry a window (B, T, 3, H, W), oldest first), ``observation.state`` -> (B, S).
* ``Latents`` is a plain dict: each image key -> patch tokens (B, P, D); ``observation.state`` -> (B, S).
* Actions given to a world model are *raw* (unnormalised, the env's units), shape (B, F, A) where F is the
  model's ``block_size``; the model normalises them itself with its own dataset statistics.
* Visual scores are in [0, 1] whatever the backend, so a phase threshold means the same for all of them.
* Tactile rewards are cosines in [-1, 1] and are differentiable with respect to the tactile latent.
"""

from __future__ import annotations

import abc
import hashlib
from collections.abc import Sequence

import torch
from torch import Tensor, nn

Latents = dict[str, Tensor]

STATE_KEY = "observation.state"


class LatentWorldModel(nn.Module, abc.ABC):
    """Action-conditioned latent dynamics over F-action blocks, with encoders and decoders."""

    #: visual camera keys the model predicts, e.g. ["observation.images.front", "observation.images.wrist"]
    camera_keys: list[str]
    #: tactile image key, or None for a vision-only model
    tactile_key: str | None
    #: actions consumed by one ``step`` (the paper's F = h = 8)
    block_size: int
    #: action dimension A
    action_dim: int

    @abc.abstractmethod
    def encode(self, observation: dict[str, Tensor]) -> Latents:
        """Encode images (and pass the state through) into latents; no gradient needed."""

    @abc.abstractmethod
    def step(self, latents: Latents, actions: Tensor) -> Latents:
        """Predict the latents one block ahead. actions: (B, F, A) raw. Differentiable w.r.t. actions."""

    @abc.abstractmethod
    def decode(self, latents: Latents, keys: list[str] | None = None) -> dict[str, Tensor]:
        """Decode image latents to (B, 3, H, W) in [0, 1] (``keys`` restricts which); state passes through."""

    def rollout(self, latents: Latents, actions: Tensor) -> list[Latents]:
        """Roll out recursively over consecutive blocks. actions: (B, n * F, A). Returns n latents."""
        num_blocks, rem = divmod(actions.shape[1], self.block_size)
        if rem or num_blocks == 0:
            raise ValueError(
                f"actions has {actions.shape[1]} steps; the world model needs a positive multiple of "
                f"block_size={self.block_size}"
            )
        out = []
        for j in range(num_blocks):
            latents = self.step(latents, actions[:, j * self.block_size : (j + 1) * self.block_size])
            out.append(latents)
        return out

    def fingerprint(self) -> str:
        """A digest of the weights (every state-dict entry, floating tensors rounded to float16): the same
        for a model and its float16-stored copy, different for other weights. A latent verifier records the
        world model whose latents it learnt on by it."""
        digest = hashlib.sha256()
        for name, tensor in sorted(self.state_dict().items()):
            tensor = tensor.detach().cpu()
            if tensor.is_floating_point():
                tensor = tensor.to(torch.float16)
            digest.update(f"{name}:{tuple(tensor.shape)}:{tensor.dtype}".encode())
            digest.update(tensor.contiguous().numpy().tobytes())
        return digest.hexdigest()[:16]


def image_keys_of(world_model: LatentWorldModel) -> list[str]:
    """The image keys a world model encodes and predicts: its cameras, then its tactile key if it has one."""
    return [*world_model.camera_keys, *([world_model.tactile_key] if world_model.tactile_key else [])]


class VisualVerifier(nn.Module, abc.ABC):
    """Text-conditioned visual reward on (imagined) frames, in [0, 1].

    Backends that use temporal context keep a sliding window of real frames (``observe``) that ``reset``
    clears, e.g. at a phase switch.
    """

    def observe(self, frame: Tensor) -> None:  # noqa: B027 - optional hook
        """Push one real frame (3, H, W) into the context window (no-op for context-free backends)."""

    def reset(self) -> None:  # noqa: B027 - optional hook
        """Start a fresh context (new episode or new phase)."""

    @abc.abstractmethod
    def score(self, frames: Tensor, text: str) -> Tensor:
        """frames: (B, 3, H, W) in [0, 1], all candidates in one batch -> (B,) in [0, 1]."""


class LatentVisualVerifier(VisualVerifier):
    """A visual reward that reads a world model's latents instead of decoded frames (in [0, 1], text-
    conditioned like any visual verifier): steering scores the imagined lookahead's latents directly,
    without decoding, and a real observation is scored through the world model's ``encode``."""

    #: the latent keys it reads: image keys -> tokens (B, P, D), and possibly the state (B, S)
    latent_keys: list[str]
    #: how many of the lookahead's chunks it reads (the last ones; 1 = the final latents only)
    num_chunks: int = 1

    @abc.abstractmethod
    def score_latents(self, trajectory: Sequence[Latents], text: str) -> Tensor:
        """trajectory: the imagined latents after each chunk of the lookahead, key -> (B, ...) each, all
        candidates in one batch (the last ``num_chunks`` are read) -> (B,) in [0, 1]."""

    def score(self, frames: Tensor, text: str) -> Tensor:
        raise TypeError(
            f"{type(self).__name__} scores world-model latents, not frames: call score_latents on "
            "world_model.encode(observation)"
        )


class TactileVerifier(nn.Module, abc.ABC):
    """Text-conditioned tactile reward computed in latent space (no decoding), differentiable."""

    def __init__(self) -> None:
        super().__init__()
        self._text_cache: dict[str, Tensor] = {}

    @abc.abstractmethod
    def _embed_text(self, text: str) -> Tensor:
        """Embed one phrase into the shared space -> (E,)."""

    @abc.abstractmethod
    def embed_tactile(self, tactile_latent: Tensor) -> Tensor:
        """Tactile latent tokens (B, P, D) -> embeddings (B, E) in the text space; differentiable."""

    @torch.no_grad()
    def embed_text(self, text: str) -> Tensor:
        """Cached text embedding (E,), computed once per phrase."""
        if text not in self._text_cache:
            self._text_cache[text] = self._embed_text(text).detach()
        return self._text_cache[text]

    def reward(self, tactile_latent: Tensor, text: str) -> Tensor:
        """Cosine between the tactile embedding and the phrase's embedding -> (B,) in [-1, 1]."""
        emb = self.embed_tactile(tactile_latent)
        txt = self.embed_text(text).to(device=emb.device, dtype=emb.dtype)
        return torch.nn.functional.cosine_similarity(emb, txt.expand_as(emb), dim=-1)
