"""Per-stage wall-clock timing of one steering step."""

from __future__ import annotations

import time
from collections import defaultdict
from contextlib import contextmanager

import torch

#: the stages every steering step reports, in the order of the paper's Table 3
STAGES = ("sampling", "interleaving", "visual_verification", "tactile_verification", "total")


class StageTimer:
    """Accumulates seconds per named stage; synchronises CUDA so GPU work is attributed correctly."""

    def __init__(self, device: torch.device | str | None = None) -> None:
        self.sync = torch.device(device).type == "cuda" if device is not None else False
        self.seconds: dict[str, float] = defaultdict(float)

    def _now(self) -> float:
        if self.sync:
            torch.cuda.synchronize()
        return time.perf_counter()

    @contextmanager
    def stage(self, name: str):
        start = self._now()
        try:
            yield
        finally:
            self.seconds[name] += self._now() - start

    def as_ms(self) -> dict[str, float]:
        """All of ``STAGES`` (0 where a stage did not run) plus any extra stage, in milliseconds."""
        out = {name: 1000.0 * self.seconds.get(name, 0.0) for name in STAGES}
        out.update({k: 1000.0 * v for k, v in self.seconds.items() if k not in out})
        return out
