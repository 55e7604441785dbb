"""Causal patch-level transformer over frames of multi-modal latents (App. B.2).

Per frame and patch position, the token is the concatenation of every modality's projected token
(Linear + LayerNorm + ReLU to ``proj_dim``), the embedded action block and the normalised state:
``D_total = n_modalities * proj_dim + action_emb_dim + state_dim`` (paper: 3 * 384 + 64 + 8 = 1224).
Attention is frame-block causal: a token of frame t attends to every token of frames <= t.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F  # noqa: N812
from torch import Tensor, nn

from lerobot_vital.world_model.configuration import DynamicsConfig


def frame_causal_mask(num_frames: int, tokens_per_frame: int, device: torch.device | None = None) -> Tensor:
    """Boolean (T*P, T*P) mask, True where attention is allowed: key frame <= query frame."""
    frame = torch.arange(num_frames, device=device).repeat_interleave(tokens_per_frame)
    return frame.unsqueeze(1) >= frame.unsqueeze(0)


class Attention(nn.Module):
    def __init__(self, dim: int, num_heads: int, head_dim: int, dropout: float):
        super().__init__()
        self.num_heads, self.head_dim = num_heads, head_dim
        self.norm = nn.LayerNorm(dim)
        self.to_qkv = nn.Linear(dim, 3 * num_heads * head_dim, bias=False)
        self.to_out = nn.Sequential(nn.Linear(num_heads * head_dim, dim), nn.Dropout(dropout))
        self.dropout = dropout

    def forward(self, x: Tensor, mask: Tensor) -> Tensor:
        b, n, _ = x.shape
        qkv = self.to_qkv(self.norm(x)).view(b, n, 3, self.num_heads, self.head_dim)
        q, k, v = qkv.permute(2, 0, 3, 1, 4)  # each (B, h, N, dh)
        out = F.scaled_dot_product_attention(
            q, k, v, attn_mask=mask, dropout_p=self.dropout if self.training else 0.0
        )
        return self.to_out(out.transpose(1, 2).reshape(b, n, -1))


class FeedForward(nn.Module):
    def __init__(self, dim: int, hidden: int, dropout: float):
        super().__init__()
        self.net = nn.Sequential(
            nn.LayerNorm(dim),
            nn.Linear(dim, hidden),
            nn.GELU(),
            nn.Dropout(dropout),
            nn.Linear(hidden, dim),
            nn.Dropout(dropout),
        )

    def forward(self, x: Tensor) -> Tensor:
        return self.net(x)


class CausalTransformer(nn.Module):
    """Pre-LN transformer; ``forward(x (B, T*P, D), mask (T*P, T*P))``."""

    def __init__(self, dim: int, depth: int, num_heads: int, head_dim: int, mlp_dim: int, dropout: float):
        super().__init__()
        self.layers = nn.ModuleList(
            nn.ModuleList([Attention(dim, num_heads, head_dim, dropout), FeedForward(dim, mlp_dim, dropout)])
            for _ in range(depth)
        )
        self.norm = nn.LayerNorm(dim)

    def forward(self, x: Tensor, mask: Tensor) -> Tensor:
        for attn, ff in self.layers:
            x = x + attn(x, mask)
            x = x + ff(x)
        return self.norm(x)


class LatentDynamics(nn.Module):
    """Predicts every modality's next-frame tokens and the next state from a window of frames.

    Args:
        modality_shapes: per modality (in a fixed order) its native (num_patches, dim).
        action_input_dim: F * A, the flattened action block.
        state_dim: S.
    """

    def __init__(
        self,
        config: DynamicsConfig,
        modality_shapes: list[tuple[int, int]],
        action_input_dim: int,
        state_dim: int,
    ):
        super().__init__()
        self.config = config
        self.modality_shapes = list(modality_shapes)
        self.num_patches = config.num_patches or max(p for p, _ in modality_shapes)
        for i, (p, _) in enumerate(modality_shapes):
            if p > self.num_patches:
                raise ValueError(
                    f"modality {i} has {p} patches but dynamics.num_patches={self.num_patches}; raise it or "
                    "leave it null"
                )
        self.state_dim = state_dim
        n = len(modality_shapes)
        self.token_dim = n * config.proj_dim + config.action_emb_dim + state_dim
        self.projections = nn.ModuleList(
            nn.Sequential(nn.Linear(d, config.proj_dim), nn.LayerNorm(config.proj_dim), nn.ReLU())
            for _, d in modality_shapes
        )
        self.action_encoder = nn.Sequential(
            nn.Linear(action_input_dim, config.action_hidden_dim),
            nn.GELU(),
            nn.Linear(config.action_hidden_dim, config.action_emb_dim),
        )
        self.pos_embedding = nn.Parameter(torch.randn(1, 1, self.num_patches, self.token_dim) * 0.02)
        self.frame_embedding = nn.Parameter(torch.zeros(1, config.num_hist, 1, self.token_dim))
        self.input_dropout = nn.Dropout(config.dropout)
        self.transformer = CausalTransformer(
            self.token_dim, config.depth, config.num_heads, config.head_dim, config.mlp_dim, config.dropout
        )
        hidden = config.head_hidden_dim or self.token_dim
        self.heads = nn.ModuleList(
            nn.Sequential(nn.Linear(self.token_dim, hidden), nn.GELU(), nn.Linear(hidden, d))
            for _, d in modality_shapes
        )
        self.state_head = nn.Sequential(
            nn.Linear(self.token_dim, hidden), nn.GELU(), nn.Linear(hidden, state_dim)
        )
        if config.predict_residual:  # start near "copy the input frame"; small, not zero, so that
            for head in [*self.heads, self.state_head]:  # d(prediction)/d(actions) is non-zero at init
                nn.init.normal_(head[-1].weight, std=1e-3)
                nn.init.zeros_(head[-1].bias)

    def parameter_groups(self) -> dict[str, list[nn.Parameter]]:
        """Parameters by the paper's learning-rate groups."""
        return {
            "transformer": list(self.transformer.parameters()),
            "action_and_pos": [
                *self.action_encoder.parameters(),
                self.pos_embedding,
                self.frame_embedding,
            ],
            "proj_and_heads": [
                *self.projections.parameters(),
                *self.heads.parameters(),
                *self.state_head.parameters(),
            ],
        }

    def embed(self, tokens: list[Tensor], actions: Tensor, state: Tensor) -> Tensor:
        """tokens[m] (B, T, P_m, D_m), actions (B, T, F*A) normalised, state (B, T, S) normalised
        -> (B, T, P, D_total)."""
        b, t = actions.shape[:2]
        parts = []
        for proj, x in zip(self.projections, tokens, strict=True):
            z = proj(x)  # (B, T, P_m, proj)
            if z.shape[2] < self.num_patches:
                z = F.pad(z, (0, 0, 0, self.num_patches - z.shape[2]))
            parts.append(z)
        act = self.action_encoder(actions).unsqueeze(2).expand(-1, -1, self.num_patches, -1)
        st = state.unsqueeze(2).expand(-1, -1, self.num_patches, -1)
        x = torch.cat([*parts, act, st], dim=-1)  # (B, T, P, D_total)
        return x + self.pos_embedding + self.frame_embedding[:, :t]

    def forward_frames(self, tokens: list[Tensor], actions: Tensor, state: Tensor) -> Tensor:
        """Transformer output for every frame of the window, (B, T, P, D_total)."""
        x = self.input_dropout(self.embed(tokens, actions, state))
        b, t, p, d = x.shape
        mask = frame_causal_mask(t, p, device=x.device)
        return self.transformer(x.reshape(b, t * p, d), mask).view(b, t, p, d)

    def forward(self, tokens: list[Tensor], actions: Tensor, state: Tensor) -> tuple[list[Tensor], Tensor]:
        """Predict the frame after the window's last one.

        Returns per modality (B, P_m, D_m) and the normalised next state (B, S).
        """
        h = self.forward_frames(tokens, actions, state)[:, -1]  # (B, P, D_total): last context frame
        preds = []
        for head, x, (p, _) in zip(self.heads, tokens, self.modality_shapes, strict=True):
            y = head(h[:, :p])  # (B, P_m, D_m)
            preds.append(x[:, -1] + y if self.config.predict_residual else y)
        ds = self.state_head(h.mean(dim=1))  # mean-pooled state head, (B, S)
        next_state = state[:, -1] + ds if self.config.predict_residual else ds
        return preds, next_state
