"""Do the world model's image decoders draw what moves? Reconstruction of held-out frames, whole frame
against foreground.

Encodes and decodes evenly spread frames of the world model's held-out episodes (its ``train_info.json``)
and reports, per camera, the mean square error over the whole frame and over the foreground: the pixels
that differ from the static scene (the per-pixel median of the cache, as the foreground-weighted training
loss defines it): the arm, the objects, the marks. A decoder that draws only the table scores well on the
first and badly on the second, and the visual verifier then scores imagined frames that barely differ.
Several world models (for example trained with and without ``autoencoder.foreground_weight``) are compared
on the same frames, in one picture: ground truth on top, one row per model.

    python benchmarks/bench_autoencoder.py --cache=/data/wipe/demos/vital_cache/joint \\
        --world_model plain=runs/l1/joint/pretrained_model weighted=runs/fg/joint/pretrained_model
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from lerobot_vital.steering.timing import machine_description
from lerobot_vital.world_model import load_world_model
from lerobot_vital.world_model.cache import FrameCache
from lerobot_vital.world_model.losses import foreground_mask
from lerobot_vital.world_model.metrics import foreground_mse, mse


def held_out_frames(frames: FrameCache, model_path: Path, count: int) -> torch.Tensor:
    info_path = model_path.parent / "train_info.json"
    if not info_path.is_file():
        raise FileNotFoundError(f"{info_path} is missing: the held-out episodes of {model_path} are unknown")
    val = json.loads(info_path.read_text())["val_episodes"]
    idx = torch.nonzero(torch.isin(frames.episode_index, torch.tensor(val))).squeeze(1)
    if len(idx) == 0:
        raise ValueError(f"the frame cache {frames.dir} has none of the held-out episodes {val}")
    return idx[torch.linspace(0, len(idx) - 1, min(count, len(idx))).round().long()]


@torch.no_grad()
def reconstruct(model, frames: FrameCache, index: torch.Tensor) -> dict[str, torch.Tensor]:
    """Decoded camera frames of ``index`` from their own encodings (no dynamics)."""
    latents = {k: model.encode_key(k, frames.images(k, index)) for k in model.camera_keys}
    return model.decode(latents, keys=list(model.camera_keys))


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--cache", required=True, help="frame cache directory (holds frames/)")
    parser.add_argument(
        "--world_model", nargs="+", required=True, help="name=path/to/pretrained_model, one or more"
    )
    parser.add_argument("--frames", type=int, default=64, help="held-out frames to reconstruct")
    parser.add_argument("--picture", default="", help="PNG: ground truth and each model's reconstruction")
    parser.add_argument("--out", default="benchmarks/results/bench_autoencoder.json")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    frames = FrameCache(Path(args.cache) / "frames")
    models = {}
    for item in args.world_model:
        name, sep, path = item.partition("=")
        if not sep or not name or not path:
            parser.error(f"--world_model {item!r}: expected name=path/to/pretrained_model")
        models[name] = Path(path)
    first = next(iter(models.values()))
    index = held_out_frames(frames, first, args.frames)
    pick = torch.linspace(0, len(index) - 1, 4).round().long()  # the frames the picture shows
    start = time.perf_counter()
    results, rows, gt_row = {}, [], {}
    for name, path in models.items():
        model = load_world_model(path).eval()
        if path != first and not torch.equal(held_out_frames(frames, path, args.frames), index):
            raise ValueError(f"{path} holds out other episodes than {first}")
        rec = reconstruct(model, frames, index)
        res = {}
        for key in model.camera_keys:
            gt = frames.images(key, index)
            pred = rec[key].clamp(0, 1)
            if pred.shape[-2:] != gt.shape[-2:]:
                gt = torch.nn.functional.interpolate(gt, size=pred.shape[-2:], mode="bilinear")
            bg = frames.background(key, gt.shape[-2:])
            fg = foreground_mse(pred, gt, bg)
            fg_frac = float(foreground_mask(gt, bg).mean())
            res[key] = {
                "mse": float(mse(pred, gt).mean()),
                "foreground_mse": float(fg[~fg.isnan()].mean()),
                "foreground_fraction": fg_frac,
            }
            rows.append((name, key, np.concatenate([pred[i].permute(1, 2, 0).numpy() for i in pick], 1)))
            gt_row.setdefault(key, np.concatenate([gt[i].permute(1, 2, 0).numpy() for i in pick], 1))
        results[name] = {"path": str(path), "cameras": res}
    seconds = time.perf_counter() - start
    print("| world model | camera | MSE | foreground MSE | foreground share |\n|---|---|---|---|---|")
    for name, r in results.items():
        for key, m in r["cameras"].items():
            print(
                f"| {name} | {key} | {m['mse']:.4f} | {m['foreground_mse']:.4f} | "
                f"{100 * m['foreground_fraction']:.1f} % |"
            )
    out = {
        "machine": machine_description(args.threads),
        "cache": args.cache,
        "frames": len(index),
        "seconds": seconds,
        "models": results,
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=2))
    print(f"wrote {args.out}")
    if args.picture:
        from PIL import Image

        keys = list(gt_row)
        lines = [np.concatenate([gt_row[k] for k in keys], 1)]
        for name in results:
            lines.append(np.concatenate([r for n, k, r in rows if n == name], 1))
        img = (np.concatenate(lines, 0).clip(0, 1) * 255).astype(np.uint8)
        Path(args.picture).parent.mkdir(parents=True, exist_ok=True)
        Image.fromarray(img).resize((img.shape[1] * 2, img.shape[0] * 2), Image.NEAREST).save(args.picture)
        print(f"wrote {args.picture} (rows: ground truth, {', '.join(results)})")


if __name__ == "__main__":
    main()
