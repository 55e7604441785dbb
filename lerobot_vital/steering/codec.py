"""Differentiable (un)normalisation with a base policy's statistics.

The base policy works on normalised observations and actions ([-1, 1] MIN_MAX actions for diffusion), while
the world model and verifiers want raw values. ``PolicyCodec`` holds its own copies of the statistics of
the base policy's ``NormalizerProcessorStep`` as buffers, so the maps are plain differentiable tensor code
that also works when the caller is inside ``torch.inference_mode()`` (the guidance gradient flows through
``unnormalize_action``).
"""

from __future__ import annotations

import torch
from lerobot.configs.types import FeatureType, NormalizationMode, PolicyFeature
from torch import Tensor, nn

ACTION = "action"
_STAT_NAMES = {
    NormalizationMode.MEAN_STD: ("mean", "std"),
    NormalizationMode.MIN_MAX: ("min", "max"),
    NormalizationMode.QUANTILES: ("q01", "q99"),
    NormalizationMode.QUANTILE10: ("q10", "q90"),
}


def _as_mode(value) -> NormalizationMode:
    return value if isinstance(value, NormalizationMode) else NormalizationMode(value)


class PolicyCodec(nn.Module):
    """Normalise / unnormalise observations and actions exactly as LeRobot's normalizer step does."""

    def __init__(
        self,
        features: dict[str, PolicyFeature],
        norm_map: dict[FeatureType | str, NormalizationMode | str],
        stats: dict[str, dict[str, Tensor]],
        eps: float = 1e-8,
    ) -> None:
        super().__init__()
        self.eps = eps
        norm_map = {FeatureType(k) if isinstance(k, str) else k: _as_mode(v) for k, v in norm_map.items()}
        self.modes: dict[str, NormalizationMode] = {}
        self._buffer_names: dict[str, tuple[str, str]] = {}
        for key, feature in features.items():
            mode = norm_map.get(feature.type, NormalizationMode.IDENTITY)
            if mode == NormalizationMode.IDENTITY or key not in stats:
                continue
            lo_name, hi_name = _STAT_NAMES[mode]
            lo = torch.as_tensor(stats[key][lo_name], dtype=torch.float32)
            hi = torch.as_tensor(stats[key][hi_name], dtype=torch.float32)
            if feature.type == FeatureType.VISUAL and lo.dim() == 1:
                lo, hi = lo.view(-1, 1, 1), hi.view(-1, 1, 1)  # (C,) -> (C, 1, 1)
            safe = key.replace(".", "__")
            self.register_buffer(f"{safe}__a", lo.clone(), persistent=False)
            self.register_buffer(f"{safe}__b", hi.clone(), persistent=False)
            self._buffer_names[key] = (f"{safe}__a", f"{safe}__b")
            self.modes[key] = mode

    @classmethod
    def from_normalizer_step(cls, step) -> PolicyCodec:
        """Build from a LeRobot ``NormalizerProcessorStep`` / ``UnnormalizerProcessorStep``."""
        flat = step.state_dict()  # {"<key>.<stat>": tensor}
        stats: dict[str, dict[str, Tensor]] = {}
        for name, value in flat.items():
            key, stat = name.rsplit(".", 1)
            stats.setdefault(key, {})[stat] = value
        return cls(step.features, step.norm_map, stats, eps=step.eps)

    def _transform(self, key: str, x: Tensor, inverse: bool) -> Tensor:
        if key not in self.modes:
            return x
        a_name, b_name = self._buffer_names[key]
        a = getattr(self, a_name).to(x.device, x.dtype)
        b = getattr(self, b_name).to(x.device, x.dtype)
        if self.modes[key] == NormalizationMode.MEAN_STD:
            return x * b + a if inverse else (x - a) / (b + self.eps)
        denom = torch.where(b - a == 0, torch.full_like(a, self.eps), b - a)
        return (x + 1) / 2 * denom + a if inverse else 2 * (x - a) / denom - 1

    def normalize(self, batch: dict[str, Tensor]) -> dict[str, Tensor]:
        return {k: self._transform(k, v, False) if torch.is_tensor(v) else v for k, v in batch.items()}

    def unnormalize(self, batch: dict[str, Tensor]) -> dict[str, Tensor]:
        return {k: self._transform(k, v, True) if torch.is_tensor(v) else v for k, v in batch.items()}

    def unnormalize_action(self, action: Tensor) -> Tensor:
        """(..., A) in the policy's space -> raw env units; differentiable."""
        return self._transform(ACTION, action, True)

    def normalize_action(self, action: Tensor) -> Tensor:
        return self._transform(ACTION, action, False)
