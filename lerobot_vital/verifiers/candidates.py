"""Candidate sets: the futures a steering step chooses between, executed for real and labelled by the simulator.

At a steering step the policy samples N candidate chunks from the same state; ``benchmarks/bench_oracle.py
--save_candidates`` executes each over the lookahead and keeps, per step, every candidate's real final
frame of each camera, the world model's imagined one (what the verifier scores at steering time) and its
real goal progress. A visual verifier is useful for mode selection exactly when its scores of such
siblings order them by that progress, which :func:`score_candidates` and
:func:`lerobot_vital.experiment.diagnostics.candidate_ranking` measure for any verifier without running the
simulator again (``benchmarks/bench_verifier_ranking.py``), and which the progress model can be trained on
(``lerobot-vital-train-verifiers --progress.candidates=...``).

One ``.npz`` file per run (numpy arrays, no pickles): ``frames.<camera>`` and ``imagined.<camera>`` (S, N,
3, H, W) uint8, ``progress`` (S, N) float32, ``text`` (S,) the visual objective, ``seed`` and ``step`` (S,)
int64. Sets recorded with their branches (:class:`Branches`) also hold what any world model needs to imagine
the same candidates again and to train on them: ``start.<key>`` (S, ...) the world model's observation at
the steering step, ``actions`` (S, N, L, A) float32 each candidate's executed raw actions over the
lookahead, ``mid.<key>`` and ``end.<key>`` (S, N, ...) its real observation after the first chunk and at
the end (images uint8 (3, H, W), the state float32), and ``complete`` (S, N) bool, false where the episode
ended inside the lookahead (its actions are then padded with the last one).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

#: which frames of a candidate: its ``real`` final frame after the lookahead, or the world model's
#: ``imagined`` one; stored under these prefixes
SOURCES = {"real": "frames.", "imagined": "imagined."}
#: where a branch's observations are stored: at the steering step (``start``, one per step), after the
#: first chunk (``mid``) and at the end of the lookahead (``end``, one per candidate)
BRANCH_POINTS = ("start", "mid", "end")


@dataclass
class Branches:
    """Each candidate's real branch over the lookahead, in the world model's raw units: ``start`` key ->
    (S, ...), ``mid`` and ``end`` key -> (S, N, ...) (images (3, H, W) uint8, the state float32), ``actions``
    (S, N, L, A) float32 and ``complete`` (S, N) bool."""

    start: dict[str, np.ndarray]
    mid: dict[str, np.ndarray]
    end: dict[str, np.ndarray]
    actions: np.ndarray
    complete: np.ndarray

    def __post_init__(self) -> None:
        s, n = self.complete.shape
        if self.actions.ndim != 4 or self.actions.shape[:2] != (s, n):
            raise ValueError(f"actions: shape {self.actions.shape}, expected ({s}, {n}, L, A)")
        if set(self.start) != set(self.mid) or set(self.mid) != set(self.end):
            raise ValueError(
                f"branch keys differ: start {sorted(self.start)}, mid {sorted(self.mid)}, end {sorted(self.end)}"
            )
        for point in BRANCH_POINTS:
            lead = (s,) if point == "start" else (s, n)
            for key, v in getattr(self, point).items():
                if v.shape[: len(lead)] != lead:
                    raise ValueError(f"{point}.{key}: shape {v.shape}, expected {lead} first")

    @property
    def keys(self) -> list[str]:
        return sorted(self.start)

    def arrays(self) -> dict[str, np.ndarray]:
        out = {f"{point}.{k}": v for point in BRANCH_POINTS for k, v in getattr(self, point).items()}
        return {**out, "actions": self.actions.astype(np.float32), "complete": self.complete.astype(bool)}

    @classmethod
    def from_arrays(cls, z, where: str) -> Branches | None:
        """The branches stored in an open ``.npz`` (None when it has none)."""
        if "actions" not in z.files:
            return None
        if "complete" not in z.files:
            raise KeyError(f"{where}: has branch actions but no 'complete'")
        points = [{k[len(p) + 1 :]: z[k] for k in z.files if k.startswith(p + ".")} for p in BRANCH_POINTS]
        return cls(*points, z["actions"], z["complete"])

    @classmethod
    def concat(cls, parts: list[Branches]) -> Branches:
        return cls(
            *(_concat([getattr(p, point) for p in parts]) for point in BRANCH_POINTS),
            np.concatenate([p.actions for p in parts]),
            np.concatenate([p.complete for p in parts]),
        )


def observation_arrays(observation: dict[str, Tensor], keys: Sequence[str]) -> dict[str, np.ndarray]:
    """One raw observation (batch of one; images in [0, 1], possibly a window) -> key -> stored array:
    images (3, H, W) uint8 (a window's last frame), anything else float32."""
    out = {}
    for key in keys:
        v = observation[key]
        if v.dim() >= 4:  # (1, 3, H, W) or (1, T, 3, H, W)
            out[key] = frame_uint8(v.reshape(-1, *v.shape[-3:])[-1])
        else:
            out[key] = v.reshape(-1).float().cpu().numpy()
    return out


def stored_observation(arrays: dict[str, np.ndarray]) -> dict[str, Tensor]:
    """Stored arrays key -> (M, ...) -> a raw world-model observation: images float in [0, 1]."""
    out = {}
    for key, array in arrays.items():
        v = torch.from_numpy(np.ascontiguousarray(array))
        out[key] = v.float() / 255.0 if v.dtype == torch.uint8 else v.float()
    return out


@dataclass
class CandidateSets:
    frames: dict[str, np.ndarray]  # camera -> (S, N, 3, H, W) uint8, the real final frames
    progress: np.ndarray  # (S, N) float32
    texts: list[str]  # (S,)
    seeds: np.ndarray  # (S,) int64, the episode's env seed
    steps: np.ndarray  # (S,) int64, the env step the candidates start from
    imagined: dict[str, np.ndarray] = field(default_factory=dict)  # camera -> (S, N, 3, H, W) uint8
    branches: Branches | None = None

    def __post_init__(self) -> None:
        s, n = self.progress.shape
        if self.branches is not None and self.branches.complete.shape != (s, n):
            raise ValueError(f"branches: {self.branches.complete.shape} candidates, expected ({s}, {n})")
        for source, frames in self.sources().items():
            for cam, f in frames.items():
                if f.shape[:2] != (s, n) or f.dtype != np.uint8:
                    raise ValueError(
                        f"{SOURCES[source]}{cam}: shape {f.shape} {f.dtype}, expected ({s}, {n}, 3, H, W) uint8"
                    )
        for name, v in (("texts", self.texts), ("seeds", self.seeds), ("steps", self.steps)):
            if len(v) != s:
                raise ValueError(f"{name}: {len(v)} entries for {s} steps")

    def __len__(self) -> int:
        return int(self.progress.shape[0])

    def sources(self) -> dict[str, dict[str, np.ndarray]]:
        return {"real": self.frames, "imagined": self.imagined}

    @property
    def cameras(self) -> list[str]:
        return list(self.frames)

    def layout(self) -> tuple:
        """(real cameras, imagined cameras, candidates per step, branch keys): what files must share to be
        joined."""
        keys = None if self.branches is None else self.branches.keys
        return sorted(self.frames), sorted(self.imagined), int(self.progress.shape[1]), keys

    def camera_frames(self, camera: str, where: str = "candidate sets", source: str = "real") -> np.ndarray:
        if source not in SOURCES:
            raise ValueError(f"source={source!r}: expected one of {list(SOURCES)}")
        frames = self.sources()[source]
        if camera not in frames:
            raise KeyError(f"{where} have no {source} frames of {camera!r}; they have {sorted(frames)}")
        return frames[camera]

    def save(self, path: str | Path) -> Path:
        """Write to ``path`` (.npz) through a temporary sibling, so an interrupted write keeps the old file."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp.npz")
        arrays = {
            SOURCES[source] + cam: f for source, frames in self.sources().items() for cam, f in frames.items()
        }
        if self.branches is not None:
            arrays.update(self.branches.arrays())
        np.savez_compressed(
            tmp,
            progress=self.progress.astype(np.float32),
            text=np.asarray(self.texts, dtype=np.str_),
            seed=self.seeds.astype(np.int64),
            step=self.steps.astype(np.int64),
            **arrays,
        )
        tmp.replace(path)
        return path

    @classmethod
    def load(cls, paths: str | Path | Sequence[str | Path]) -> CandidateSets:
        """Read one or more files, or directories of them (``lerobot-vital-record-candidates`` writes one per
        episode), concatenated in the given order (a directory's in name order); they must share their
        :meth:`layout`."""
        paths = candidate_files(paths)
        parts = []
        for p in paths:
            if not Path(p).is_file():
                raise FileNotFoundError(f"candidate-set file {p} does not exist")
            with np.load(p, allow_pickle=False) as z:
                missing = {"progress", "text", "seed", "step"} - set(z.files)
                if missing:
                    raise KeyError(f"{p}: not a candidate-set file, it lacks {sorted(missing)}")
                real, imagined = (
                    {k[len(pre) :]: z[k] for k in z.files if k.startswith(pre)} for pre in SOURCES.values()
                )
                texts = [str(t) for t in z["text"]]
                branches = Branches.from_arrays(z, str(p))
                parts.append(cls(real, z["progress"], texts, z["seed"], z["step"], imagined, branches))
        for p, part in zip(paths[1:], parts[1:], strict=True):
            if part.layout() != parts[0].layout():
                raise ValueError(
                    f"{p}: (cameras, imagined cameras, candidates, branch keys) {part.layout()}, but "
                    f"{paths[0]} has "
                    f"{parts[0].layout()}"
                )
        return cls(
            _concat([p.frames for p in parts]),
            np.concatenate([p.progress for p in parts]),
            [t for p in parts for t in p.texts],
            np.concatenate([p.seeds for p in parts]),
            np.concatenate([p.steps for p in parts]),
            _concat([p.imagined for p in parts]),
            None if parts[0].branches is None else Branches.concat([p.branches for p in parts]),
        )


def load_branches(paths: Sequence[str | Path]) -> Branches:
    """The branches of the candidate sets at ``paths`` (files or directories, as :meth:`CandidateSets.load`);
    sets recorded without them are refused, naming ``branches``."""
    sets = CandidateSets.load(paths)
    if sets.branches is None:
        raise ValueError(
            f"branches={list(map(str, paths))}: these candidate sets were recorded without their branches"
        )
    return sets.branches


def candidate_files(paths: str | Path | Sequence[str | Path]) -> list[Path]:
    """The candidate-set files named by ``paths``: files, or directories of them (in name order)."""
    given = [paths] if isinstance(paths, str | Path) else list(paths)
    found: list[Path] = []
    for p in given:
        if Path(p).is_dir():
            inside = sorted(f for f in Path(p).glob("*.npz") if not f.name.endswith(".tmp.npz"))
            if not inside:
                raise FileNotFoundError(f"candidate-set directory {p} holds no .npz files")
            found += inside
        else:
            found.append(Path(p))
    if not found:
        raise ValueError("no candidate-set files given")
    return found


def _concat(stores: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    return {k: np.concatenate([s[k] for s in stores]) for k in stores[0]}


@dataclass
class CandidateSetWriter:
    """Collects one steering step at a time (:meth:`add`) and builds the :class:`CandidateSets`."""

    frames: dict[str, list[np.ndarray]] = field(default_factory=dict)
    imagined: dict[str, list[np.ndarray]] = field(default_factory=dict)
    progress: list[np.ndarray] = field(default_factory=list)
    texts: list[str] = field(default_factory=list)
    seeds: list[int] = field(default_factory=list)
    steps: list[int] = field(default_factory=list)
    branches: list[dict] = field(default_factory=list)

    def add(
        self,
        frames: dict[str, np.ndarray],
        progress: Sequence[float],
        text: str,
        seed: int,
        step: int,
        imagined: dict[str, np.ndarray] | None = None,
        branch: dict | None = None,
    ) -> None:
        """frames: camera -> (N, 3, H, W) uint8, the N candidates' real final frames; progress: (N,);
        imagined: camera -> (N, 3, H, W) uint8, the world model's imagined final frames; branch: the step's
        :class:`Branches` entries (``start`` key -> array, ``mid`` / ``end`` key -> (N, ...), ``actions``
        (N, L, A), ``complete`` (N,)), given at every step or at none."""
        imagined = imagined or {}
        if self.texts and (branch is None) != (not self.branches):
            raise ValueError("branches must be given at every step or at none")
        if self.texts and (set(frames), set(imagined)) != (set(self.frames), set(self.imagined)):
            raise ValueError(
                f"cameras {sorted(frames)} / imagined {sorted(imagined)} differ from the earlier steps' "
                f"{sorted(self.frames)} / {sorted(self.imagined)}"
            )
        for store, given in ((self.frames, frames), (self.imagined, imagined)):
            for cam, f in given.items():
                store.setdefault(cam, []).append(np.asarray(f, np.uint8))
        self.progress.append(np.asarray(progress, np.float32))
        self.texts.append(text)
        self.seeds.append(int(seed))
        self.steps.append(int(step))
        if branch is not None:
            self.branches.append(branch)

    def __len__(self) -> int:
        return len(self.texts)

    def build(self) -> CandidateSets:
        if not self.texts:
            raise ValueError("no candidate sets were added")
        return CandidateSets(
            {k: np.stack(v) for k, v in self.frames.items()},
            np.stack(self.progress),
            list(self.texts),
            np.asarray(self.seeds, np.int64),
            np.asarray(self.steps, np.int64),
            {k: np.stack(v) for k, v in self.imagined.items()},
            self._branches(),
        )

    def _branches(self) -> Branches | None:
        if not self.branches:
            return None

        def stack(point: str) -> dict[str, np.ndarray]:
            return {k: np.stack([b[point][k] for b in self.branches]) for k in self.branches[0][point]}

        return Branches(
            *(stack(point) for point in BRANCH_POINTS),
            np.stack([np.asarray(b["actions"], np.float32) for b in self.branches]),
            np.stack([np.asarray(b["complete"], bool) for b in self.branches]),
        )


def frames_uint8(frames: Tensor) -> np.ndarray:
    """Float frames in [0, 1], any leading shape -> the same shape in uint8."""
    return (frames.clamp(0, 1) * 255).round().to(torch.uint8).cpu().numpy()


def frame_uint8(frame: Tensor) -> np.ndarray:
    """(1, 3, H, W) or (3, H, W) float frame in [0, 1] -> (3, H, W) uint8."""
    return frames_uint8(frame.reshape(frame.shape[-3:]))


def score_candidates(
    sets: CandidateSets,
    score: Callable[[Tensor, str], Tensor],
    camera: str,
    source: str = "real",
    batch_steps: int = 64,
) -> np.ndarray:
    """(S, N) scores of every candidate's ``source`` (real or imagined) final ``camera`` frame; ``score(frames
    (M, 3, H, W) in [0, 1], text) -> (M,)`` is a visual verifier's ``score``."""
    frames = sets.camera_frames(camera, source=source)
    s, n = sets.progress.shape
    out = np.zeros((s, n), np.float64)
    for start in range(0, s, batch_steps):
        # steps that share a text are scored in one call
        by_text: dict[str, list[int]] = {}
        for i in range(start, min(start + batch_steps, s)):
            by_text.setdefault(sets.texts[i], []).append(i)
        for text, idx in by_text.items():
            x = torch.from_numpy(frames[idx].reshape(-1, *frames.shape[2:])).float() / 255.0
            with torch.inference_mode():
                out[idx] = score(x, text).float().cpu().numpy().reshape(len(idx), n)
    return out


def rank_candidates(scores: np.ndarray, progress: np.ndarray) -> list[dict]:
    """Per step, the records :func:`lerobot_vital.experiment.diagnostics.candidate_ranking` summarises."""
    return [
        {"outcomes": [{"real_score": float(a), "progress": float(b)} for a, b in zip(s, p, strict=True)]}
        for s, p in zip(scores, progress, strict=True)
    ]
