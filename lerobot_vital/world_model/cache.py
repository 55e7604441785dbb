"""Frame and latent caches stored beside a LeRobotDataset.

``frames/``: one sequential pass over the dataset writes every frame's images (uint8, resized to the model
resolution), state, action, episode and frame index in chunks of ``chunk_size`` frames.
``latents-<fingerprint>/``: every frame encoded once by the world model's encoders (all cameras; tactile
windows of the encoder's length, clamped at episode starts; the episode's first tactile frame as the
no-contact background). Both are resumable: a chunk is written to a temporary file and renamed, so a
finished chunk is complete and an interrupted run redoes only the missing chunks. With accelerate, chunks
are spread over processes (chunk i on process i % world size).
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
from dataclasses import dataclass
from pathlib import Path

import torch
import torch.nn.functional as F  # noqa: N812
from safetensors import safe_open
from safetensors.torch import load_file, save_file
from torch import Tensor
from tqdm import tqdm

logger = logging.getLogger(__name__)

FRAMES_DIR = "frames"
META_NAME = "meta.json"


@dataclass
class CacheConfig:
    """Where and how the caches are built."""

    #: cache directory; None = ``<dataset root>/vital_cache``.
    cache_dir: str | None = None
    #: frames per chunk file (the unit of resumption).
    chunk_size: int = 1024
    #: frames per encoder forward pass.
    batch_size: int = 64
    #: DataLoader workers reading the dataset during the frame pass.
    num_workers: int = 0


def _chunk_name(i: int) -> str:
    return f"chunk-{i:05d}.safetensors"


def _atomic_save(tensors: dict[str, Tensor], path: Path) -> None:
    tmp = path.with_name(path.name + ".tmp")
    save_file({k: v.contiguous() for k, v in tensors.items()}, str(tmp))
    os.replace(tmp, path)


def write_json_atomic(path: Path, meta: dict) -> None:
    """Write ``meta`` as JSON to a sibling and rename it over ``path``: never a half-written file."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(meta, indent=2))
    os.replace(tmp, path)


def swap_in_dir(tmp: Path, target: Path) -> None:
    """Put the complete directory ``tmp`` at ``target``, the old ``target`` (if any) kept until then:
    an interrupted call leaves one of the two whole."""
    if target.exists():
        old = target.with_name(target.name + ".old")
        if old.exists():
            shutil.rmtree(old)
        os.replace(target, old)
        os.replace(tmp, target)
        shutil.rmtree(old)
    else:
        target.parent.mkdir(parents=True, exist_ok=True)
        os.replace(tmp, target)


def check_dataset_keys(features: dict, keys: list[str], source: str) -> None:
    """Clear error naming the missing keys and listing the dataset's own keys."""
    missing = [k for k in keys if k not in features]
    if missing:
        raise KeyError(f"dataset {source} has no feature(s) {missing}; its features are {sorted(features)}")


def _to_chw_float(x: Tensor) -> Tensor:
    """Dataset image (B, 3, H, W) float [0, 1] or (B, H, W, 3) uint8 -> (B, 3, H, W) float [0, 1]."""
    if x.dtype == torch.uint8:
        x = x.float() / 255.0
    if x.shape[-1] == 3 and x.shape[1] != 3:
        x = x.permute(0, 3, 1, 2)
    return x.float()


def resize_to_uint8(images: Tensor, size: int) -> Tensor:
    """(B, 3, H, W) float [0, 1] -> (B, 3, size, size) uint8."""
    if images.shape[-2:] != (size, size):
        images = F.interpolate(
            images, size=(size, size), mode="bilinear", align_corners=False, antialias=True
        )
    return (images.clamp(0, 1) * 255.0).round().to(torch.uint8)


def _without_layout(meta: dict) -> dict:
    """Cache metadata minus its storage layout (``chunk_size``), which readers take from the cache."""
    return {k: v for k, v in meta.items() if k != "chunk_size"}


def build_frame_cache(
    dataset,
    out_dir: str | Path,
    image_keys: list[str],
    state_key: str,
    action_key: str,
    image_size: int,
    config: CacheConfig,
    accelerator=None,
) -> Path:
    """One sequential pass over a LeRobotDataset -> ``out_dir/frames`` (resumable, chunked)."""
    check_dataset_keys(dataset.features, [*image_keys, state_key, action_key], str(dataset.root))
    out = Path(out_dir) / FRAMES_DIR
    out.mkdir(parents=True, exist_ok=True)
    n = len(dataset)
    meta = {
        "num_frames": n,
        "chunk_size": config.chunk_size,
        "image_keys": list(image_keys),
        "state_key": state_key,
        "action_key": action_key,
        "image_size": image_size,
        "fps": dataset.fps,
    }
    meta_path = out / META_NAME
    if meta_path.is_file():
        old = json.loads(meta_path.read_text())
        if _without_layout(old) != _without_layout(meta):
            raise ValueError(f"{meta_path} was built with {old}, not {meta}; delete {out} or set cache_dir")
        meta = old  # an existing cache keeps its chunk layout
    else:
        write_json_atomic(meta_path, meta)
    chunk_size = meta["chunk_size"]
    num_chunks = (n + chunk_size - 1) // chunk_size
    rank, world = (accelerator.process_index, accelerator.num_processes) if accelerator else (0, 1)
    todo = [i for i in range(num_chunks) if i % world == rank and not (out / _chunk_name(i)).is_file()]
    for ci in tqdm(todo, desc="frame cache", disable=not todo):
        lo, hi = ci * chunk_size, min(n, (ci + 1) * chunk_size)
        loader = torch.utils.data.DataLoader(
            torch.utils.data.Subset(dataset, range(lo, hi)),
            batch_size=config.batch_size,
            num_workers=config.num_workers,
            shuffle=False,
        )
        parts: dict[str, list[Tensor]] = {}
        for item in loader:
            row = {k: resize_to_uint8(_to_chw_float(item[k]), image_size) for k in image_keys}
            row["state"] = item[state_key].float()
            row["action"] = item[action_key].float()
            row["episode_index"] = item["episode_index"].long()
            row["frame_index"] = item["frame_index"].long()
            for k, v in row.items():
                parts.setdefault(k, []).append(v)
        _atomic_save({k: torch.cat(v) for k, v in parts.items()}, out / _chunk_name(ci))
    if accelerator is not None:
        accelerator.wait_for_everyone()
    return out


class FrameCache:
    """Read access to a frame cache: scalars in memory, images by index from the chunk files."""

    def __init__(self, directory: str | Path):
        self.dir = Path(directory)
        meta_path = self.dir / META_NAME
        if not meta_path.is_file():
            raise FileNotFoundError(f"no frame cache at {self.dir} ({META_NAME} missing)")
        self.meta = json.loads(meta_path.read_text())
        self.num_frames: int = self.meta["num_frames"]
        self.chunk_size: int = self.meta["chunk_size"]
        self.image_keys: list[str] = self.meta["image_keys"]
        num_chunks = (self.num_frames + self.chunk_size - 1) // self.chunk_size
        self.files = [self.dir / _chunk_name(i) for i in range(num_chunks)]
        absent = [f.name for f in self.files if not f.is_file()]
        if absent:
            raise FileNotFoundError(
                f"frame cache {self.dir} is incomplete: missing {absent[:5]}; rebuild to resume"
            )
        cols: dict[str, list[Tensor]] = {}
        for f in self.files:
            with safe_open(str(f), framework="pt") as fh:
                for k in ("state", "action", "episode_index", "frame_index"):
                    cols.setdefault(k, []).append(fh.get_tensor(k))
        self.state = torch.cat(cols["state"])  # (N, S)
        self.action = torch.cat(cols["action"])  # (N, A)
        self.episode_index = torch.cat(cols["episode_index"])  # (N,)
        self.frame_index = torch.cat(cols["frame_index"])  # (N,)
        # first global index of each frame's episode (frames of an episode are contiguous)
        start = torch.ones(self.num_frames, dtype=torch.bool)
        start[1:] = self.episode_index[1:] != self.episode_index[:-1]
        starts = torch.nonzero(start).squeeze(1)
        self.episode_start = starts[torch.cumsum(start.long(), 0) - 1]  # (N,)
        self._images: dict[str, Tensor] = {}
        self._backgrounds: dict[str, Tensor] = {}

    def __len__(self) -> int:
        return self.num_frames

    def load_images(self, key: str) -> Tensor:
        """All frames of one key, (N, 3, S, S) uint8 (kept in memory after the first call)."""
        if key not in self.image_keys:
            raise KeyError(f"frame cache has no {key!r}; keys: {self.image_keys}")
        if key not in self._images:
            self._images[key] = torch.cat([load_file(str(f))[key] for f in self.files])
        return self._images[key]

    def images(self, key: str, index: Tensor) -> Tensor:
        """Frames at ``index`` (any shape) -> (*index.shape, 3, S, S) float in [0, 1]."""
        imgs = self.load_images(key)[index.flatten()]
        return (imgs.float() / 255.0).view(*index.shape, *imgs.shape[1:])

    def background(self, key: str, size: tuple[int, int] | None = None, max_frames: int = 512) -> Tensor:
        """The static scene of one key: the per-pixel median of up to ``max_frames`` frames spread evenly
        over the whole cache, (3, S, S) float in [0, 1] (resized to ``size`` if given), computed once per key.

        What differs from it is what the episodes change: the arm, the objects and where they were put,
        the marks to wipe, a tactile imprint.
        """
        if key not in self._backgrounds:
            imgs = self.load_images(key)
            pick = torch.linspace(0, self.num_frames - 1, min(max_frames, self.num_frames)).round().long()
            self._backgrounds[key] = imgs[pick].median(dim=0).values
        bg = self._backgrounds[key].float() / 255.0
        if size is not None and tuple(bg.shape[-2:]) != tuple(size):
            bg = torch.nn.functional.interpolate(bg[None], size=tuple(size), mode="bilinear")[0]
        return bg

    def window_index(self, index: Tensor, length: int) -> Tensor:
        """(n,) -> (n, length) indices of each frame's window, oldest first, clamped at episode start."""
        offsets = torch.arange(-length + 1, 1)
        return torch.maximum(index.unsqueeze(1) + offsets, self.episode_start[index].unsqueeze(1))


def encoder_fingerprint(model) -> str:
    """Hash of the encoders' weights and configs: the latent cache of a retrained encoder is a new one."""
    h = hashlib.sha1()
    for key in model.image_keys:
        enc = model.encoder_for(key)
        h.update(key.encode())
        h.update(json.dumps(enc.config.__dict__, sort_keys=True, default=str).encode())
    for name in ("rgb_encoder", "tactile_encoder"):
        enc = getattr(model, name)
        if enc is None:
            continue
        for k, v in sorted(enc.state_dict().items()):
            h.update(k.encode())
            h.update(str(tuple(v.shape)).encode())
            # every value's bytes (no sum, whose rounding depends on the number of torch threads): the
            # same weights give the same fingerprint on any machine, and any changed weight a new one
            h.update(v.detach().cpu().float().contiguous().numpy().tobytes())
    return h.hexdigest()[:12]


@torch.no_grad()
def build_latent_cache(
    model, frames: FrameCache, out_dir: str | Path, config: CacheConfig, accelerator=None
) -> Path:
    """Encode every cached frame once -> ``out_dir/latents-<fingerprint>`` (fp16, resumable)."""
    fp = encoder_fingerprint(model)
    out = Path(out_dir) / f"latents-{fp}"
    out.mkdir(parents=True, exist_ok=True)
    missing = [k for k in model.image_keys if k not in frames.image_keys]
    if missing:
        raise KeyError(f"frame cache {frames.dir} lacks {missing}; it has {frames.image_keys}")
    meta = {"num_frames": frames.num_frames, "chunk_size": config.chunk_size, "keys": model.image_keys}
    if (out / META_NAME).is_file():
        old = json.loads((out / META_NAME).read_text())
        if _without_layout(old) != _without_layout({**meta, "fingerprint": fp}):
            raise ValueError(f"{out / META_NAME} was built with {old}, not {meta}; delete {out}")
        meta = old  # an existing cache keeps its chunk layout
    else:
        write_json_atomic(out / META_NAME, {**meta, "fingerprint": fp})
    chunk_size = meta["chunk_size"]
    device = accelerator.device if accelerator else next(model.parameters()).device
    was_training = model.training
    model.eval()
    n = frames.num_frames
    num_chunks = (n + chunk_size - 1) // chunk_size
    rank, world = (accelerator.process_index, accelerator.num_processes) if accelerator else (0, 1)
    todo = [i for i in range(num_chunks) if i % world == rank and not (out / _chunk_name(i)).is_file()]
    for ci in tqdm(todo, desc="latent cache", disable=not todo):
        lo, hi = ci * chunk_size, min(n, (ci + 1) * chunk_size)
        parts: dict[str, list[Tensor]] = {k: [] for k in model.image_keys}
        for b0 in range(lo, hi, config.batch_size):
            idx = torch.arange(b0, min(hi, b0 + config.batch_size))
            for key in model.image_keys:
                enc = model.encoder_for(key)
                if key == model.tactile_key and enc.num_frames > 1:
                    x = frames.images(key, frames.window_index(idx, enc.num_frames))  # (b, T, 3, S, S)
                else:
                    x = frames.images(key, idx)  # (b, 3, S, S)
                bg = frames.images(key, frames.episode_start[idx]) if enc.uses_background else None
                z = model.encode_key(key, x.to(device), None if bg is None else bg.to(device))
                parts[key].append(z.half().cpu())
        _atomic_save({k: torch.cat(v) for k, v in parts.items()}, out / _chunk_name(ci))
    if accelerator is not None:
        accelerator.wait_for_everyone()
    model.train(was_training)
    return out


def load_latent_cache(directory: str | Path) -> dict[str, Tensor]:
    """All chunks of a latent cache -> {image key: (N, P, D) fp16}."""
    directory = Path(directory)
    meta = json.loads((directory / META_NAME).read_text())
    num_chunks = (meta["num_frames"] + meta["chunk_size"] - 1) // meta["chunk_size"]
    files = [directory / _chunk_name(i) for i in range(num_chunks)]
    absent = [f.name for f in files if not f.is_file()]
    if absent:
        raise FileNotFoundError(f"latent cache {directory} is incomplete: missing {absent[:5]}")
    parts = [load_file(str(f)) for f in files]
    return {k: torch.cat([p[k] for p in parts]) for k in meta["keys"]}
