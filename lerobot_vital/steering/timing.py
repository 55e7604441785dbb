"""Per-stage wall-clock timing of one steering step."""

from __future__ import annotations

import os
import platform
import time
from collections import defaultdict
from contextlib import contextmanager
from pathlib import Path

import torch

#: the stages every steering step reports, in the order of the paper's Table 3
STAGES = ("sampling", "interleaving", "visual_verification", "tactile_verification", "total")


def cpu_name(cpuinfo: str | Path = "/proc/cpuinfo") -> str:
    """The CPU's model name (Linux ``/proc/cpuinfo``; else :func:`platform.processor`, else the architecture).

    Reports carry it because results depend on it: the steered rollouts are chaotic, and two CPUs that
    round a matrix product differently (other vector units, other kernels) can end an episode differently.
    """
    try:
        for line in Path(cpuinfo).read_text().splitlines():
            key, _, value = line.partition(":")
            if key.strip() in ("model name", "Model", "cpu model") and value.strip():
                return value.strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine_description(threads: int | None = None, device: str = "cpu") -> str:
    """``x86_64 CPU (AMD EPYC, 2 cores)`` plus ``, 1 torch thread(s)`` with ``threads`` and ``, device=cuda``
    (with that GPU's name) off the CPU: the ``machine`` field of every report and benchmark JSON."""
    text = f"{platform.machine()} CPU ({cpu_name()}, {os.cpu_count()} cores)"
    if threads is not None:
        text += f", {threads} torch thread(s)"
    if device != "cpu":
        name = (
            torch.cuda.get_device_name(device)
            if device.startswith("cuda") and torch.cuda.is_available()
            else ""
        )
        text += f", device={device}" + (f" ({name})" if name else "")
    return text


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
