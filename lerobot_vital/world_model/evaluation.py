"""Held-out evaluation: latent rollout errors and the paper's sliding-window image protocol (App. D)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from lerobot_vital.world_model import metrics as M
from lerobot_vital.world_model.cache import FrameCache
from lerobot_vital.world_model.losses import OptionalLPIPS, within_group
from lerobot_vital.world_model.model import VitalWorldModel
from lerobot_vital.world_model.trainer import branch_steps, branch_windows, gather_windows, window_starts


def _subsample(starts: Tensor, max_windows: int, seed: int) -> Tensor:
    if max_windows and len(starts) > max_windows:
        g = torch.Generator().manual_seed(seed)
        starts = starts[torch.randperm(len(starts), generator=g)[:max_windows]].sort().values
    return starts


@torch.no_grad()
def latent_rollout_errors(
    model: VitalWorldModel,
    latents: dict[str, Tensor],
    frames: FrameCache,
    episodes: list[int],
    num_chunks: int = 2,
    max_windows: int = 256,
    batch_size: int = 64,
    seed: int = 0,
) -> dict[str, float]:
    """Latent MSE of recursive ``num_chunks``-block rollouts vs. copying the last observed latent.

    Keys: ``latent_mse/<h>`` and ``copy_mse/<h>`` (mean over image modalities, h = 1..num_chunks) and
    ``improvement/<h>`` = 1 - latent / copy, plus per-modality ``latent_mse/<h>/<key>``.
    """
    was = model.training
    model.eval()
    starts = _subsample(window_starts(frames, episodes, num_chunks, model.block_size), max_windows, seed)
    if len(starts) == 0:
        raise ValueError(f"no held-out window of {num_chunks} blocks fits in episodes {episodes}")
    sums: dict[str, float] = {}
    for b0 in range(0, len(starts), batch_size):
        s = starts[b0 : b0 + batch_size]
        tokens, actions, states = gather_windows(model, latents, frames, s, num_chunks)
        cur = [t[:, 0] for t in tokens]
        st = states[:, 0]
        for h in range(1, num_chunks + 1):
            cur, st = model.dynamics([c.unsqueeze(1) for c in cur], actions[:, h - 1 : h], st.unsqueeze(1))
            for key, p, t in zip(model.image_keys, cur, tokens, strict=True):
                n = len(s)
                sums[f"latent_mse/{h}/{key}"] = (
                    sums.get(f"latent_mse/{h}/{key}", 0.0) + float(((p - t[:, h]) ** 2).mean()) * n
                )
                sums[f"copy_mse/{h}/{key}"] = (
                    sums.get(f"copy_mse/{h}/{key}", 0.0) + float(((t[:, 0] - t[:, h]) ** 2).mean()) * n
                )
            sums[f"state_mse/{h}"] = sums.get(f"state_mse/{h}", 0.0) + float(
                ((st - states[:, h]) ** 2).mean()
            ) * len(s)
    out = {k: v / len(starts) for k, v in sums.items()}
    for h in range(1, num_chunks + 1):
        lat = float(np.mean([out[f"latent_mse/{h}/{k}"] for k in model.image_keys]))
        cp = float(np.mean([out[f"copy_mse/{h}/{k}"] for k in model.image_keys]))
        out[f"latent_mse/{h}"], out[f"copy_mse/{h}"] = lat, cp
        out[f"improvement/{h}"] = 1.0 - lat / max(cp, 1e-12)
    out["num_windows"] = float(len(starts))
    model.train(was)
    return out


@torch.no_grad()
def sibling_r2(model: VitalWorldModel, branches, batch_size: int = 64) -> dict[str, float]:
    """How much of what differs between the candidates of one steering step the world model predicts.

    ``branches`` (:class:`~lerobot_vital.verifiers.candidates.Branches`): every candidate's real
    observation after each block of its executed actions, from one stored start per step. Each complete
    candidate is rolled out from its step's start with its own actions; per block ``h`` and key (every
    image key's tokens, then the normalised state) the prediction and the encoded real observation are
    centred on their step's mean over its candidates, and ``sibling_r2/<h>/<key>`` = 1 - SSE / SS of the
    centred real ones. Steering compares candidates of one state, so this (not the plain latent MSE, which
    the part all siblings share dominates) is what the verifiers can read: 0 means the world model imagines
    every candidate alike. Also ``sibling_rms/<h>/<key>`` of the real and ``pred_rms`` of the predicted
    differences, and ``num_candidates`` / ``num_steps``; steps with one complete candidate are left out.
    """
    if not (np.asarray(branches.complete).sum(1) > 1).any():  # before encoding every branch
        raise ValueError("no steering step has two complete candidate branches to compare")
    was = model.training
    model.eval()
    windows = branch_windows(model, branches, batch_size)
    steps = branch_steps(model, windows)
    keep = torch.cat(steps)  # rows of the steps with siblings, in their order
    tokens, actions, states = [t[keep] for t in windows.tokens], windows.actions[keep], windows.states[keep]
    group = windows.step[keep]
    out: dict[str, float] = {}
    preds: list[list[Tensor]] = [[] for _ in range(actions.shape[1])]
    pred_states: list[list[Tensor]] = [[] for _ in range(actions.shape[1])]
    for lo in range(0, len(group), batch_size):
        cur = [t[lo : lo + batch_size, 0].float() for t in tokens]
        st = states[lo : lo + batch_size, 0]
        for h in range(actions.shape[1]):
            a = actions[lo : lo + batch_size, h : h + 1]
            cur, st = model.dynamics([c.unsqueeze(1) for c in cur], a, st.unsqueeze(1))
            preds[h].append(torch.cat([c.flatten(1) for c in cur], dim=1))
            pred_states[h].append(st)
    sizes = [t.shape[2] * t.shape[3] for t in tokens]
    for h in range(actions.shape[1]):
        pred = torch.cat(preds[h]).split(sizes, dim=1)
        pairs = [
            *zip(model.image_keys, pred, (t[:, h + 1].float().flatten(1) for t in tokens), strict=True),
            ("state", torch.cat(pred_states[h]), states[:, h + 1]),
        ]
        for key, p, t in pairs:
            cp, ct = within_group(p.double(), group), within_group(t.double(), group)
            ss = float((ct**2).sum())
            out[f"sibling_r2/{h + 1}/{key}"] = 1.0 - float(((cp - ct) ** 2).sum()) / max(ss, 1e-12)
            out[f"sibling_rms/{h + 1}/{key}"] = float((ct**2).mean().sqrt())
            out[f"pred_rms/{h + 1}/{key}"] = float((cp**2).mean().sqrt())
    out["num_candidates"] = float(len(group))
    out["num_steps"] = float(len(steps))
    model.train(was)
    return out


@torch.no_grad()
def sliding_window_image_metrics(
    model: VitalWorldModel,
    latents: dict[str, Tensor],
    frames: FrameCache,
    episodes: list[int],
    max_windows: int = 256,
    batch_size: int = 32,
    seed: int = 0,
    compute_fid: bool = True,
    light_azimuths: tuple[float, float, float] = (90.0, 210.0, 330.0),
    light_elevation: float = 45.0,
    per_window: dict | None = None,
) -> dict[str, dict[str, float | None]]:
    """Sliding-window protocol: from the real observation at t (tactile window ending at t) and actions
    t..t+F-1, predict frame t+F; advance one step and repeat. Returns {"model": {...}, "copy_last": {...}}
    with per-camera RGB metrics and tactile metrics (flow/gradient/height against the frame at t), each
    with its standard error over windows (``<metric>_se``). ``per_window``, if given, receives every
    window's values ({method: {metric: [...]}}) for paired comparisons (``paired_differences``)."""
    model.eval()
    starts = _subsample(window_starts(frames, episodes, 1, model.block_size), max_windows, seed)
    lpips = OptionalLPIPS()
    fids = {m: {k: M.FID() for k in model.camera_keys} for m in ("model", "copy_last")} if compute_fid else {}
    acc: dict[str, dict[str, list[float]]] = {"model": {}, "copy_last": {}}

    def add(method: str, name: str, values) -> None:
        acc[method].setdefault(name, []).extend(np.atleast_1d(np.asarray(values, dtype=np.float64)).tolist())

    for b0 in range(0, len(starts), batch_size):
        s = starts[b0 : b0 + batch_size]
        tokens, actions, states = gather_windows(model, latents, frames, s, 1)
        preds, _ = model.dynamics([t[:, :1] for t in tokens], actions, states[:, :1])
        pred_latents = dict(zip(model.image_keys, preds, strict=True))
        decoded = model.decode(pred_latents, model.image_keys)
        for key in model.image_keys:
            gt = frames.images(key, s + model.block_size)
            ctx = frames.images(key, s)
            pred = decoded[key]
            if pred.shape[-2:] != gt.shape[-2:]:
                gt = torch.nn.functional.interpolate(gt, size=pred.shape[-2:], mode="bilinear")
                ctx = torch.nn.functional.interpolate(ctx, size=pred.shape[-2:], mode="bilinear")
            for method, img in (("model", pred), ("copy_last", ctx)):
                if key in model.camera_keys:
                    add(method, f"{key}/mse", M.mse(img, gt))
                    add(method, f"{key}/mae", M.mae(img, gt))
                    fg = M.foreground_mse(img, gt, frames.background(key, gt.shape[-2:]))
                    add(method, f"{key}/fg_mse", fg[~fg.isnan()])
                    add(method, f"{key}/psnr", M.psnr(img, gt))
                    add(method, f"{key}/ssim", M.ssim(img, gt))
                    if lpips.available:
                        add(method, f"{key}/lpips", lpips(img, gt))
                    if compute_fid:
                        fids[method][key].update(img, gt)
                else:
                    bg = frames.images(key, frames.episode_start[s])
                    add(method, f"{key}/grad_cos", M.gradient_cosine(img, gt))
                    for i in range(len(s)):
                        epe, ae = M.flow_errors(ctx[i], img[i], gt[i])
                        add(method, f"{key}/flow_epe", epe)
                        add(method, f"{key}/flow_ae", ae)
                        hp = M.photometric_stereo_height(img[i], bg[i], light_azimuths, light_elevation)
                        hg = M.photometric_stereo_height(gt[i], bg[i], light_azimuths, light_elevation)
                        add(method, f"{key}/height_mae", float((hp - hg).abs().mean()))
                        add(method, f"{key}/height_rmse", float(((hp - hg) ** 2).mean().sqrt()))
    out: dict[str, dict[str, float | None]] = {}
    for method, values in acc.items():
        out[method] = {k: float(np.mean(v)) for k, v in sorted(values.items())}
        # standard error over windows (the windows are the same for every model: compare paired)
        out[method] |= {f"{k}_se": standard_error(v) for k, v in values.items() if len(v) > 1}
        for key in model.camera_keys:
            if not lpips.available:
                out[method][f"{key}/lpips"] = None
            out[method][f"{key}/fid"] = fids[method][key].compute() if compute_fid else None
    out["model"]["num_windows"] = float(len(starts))
    if per_window is not None:
        per_window.update(acc)
    return out


def standard_error(values) -> float:
    """Standard error of the mean of ``values`` (sample standard deviation over sqrt(n), n >= 2)."""
    v = np.asarray(values, np.float64)
    return float(v.std(ddof=1) / np.sqrt(len(v)))


def paired_differences(a: dict[str, list[float]], b: dict[str, list[float]]) -> dict[str, dict[str, float]]:
    """Mean and standard error of ``a - b`` per metric over the same windows (two models evaluated with the
    same episodes, ``max_windows`` and seed); metrics whose window counts differ are skipped."""
    out = {}
    for name in sorted(set(a) & set(b)):
        if len(a[name]) != len(b[name]) or len(a[name]) < 2:
            continue
        d = np.asarray(a[name], np.float64) - np.asarray(b[name], np.float64)
        out[name] = {"mean": float(d.mean()), "se": standard_error(d), "n": len(d)}
    return out


@torch.no_grad()
def rollout_figure(
    model: VitalWorldModel,
    latents: dict[str, Tensor],
    frames: FrameCache,
    episode: int,
    path: str | Path,
    num_columns: int = 6,
) -> Path:
    """Rows per image key: ground truth, sliding-window prediction, |difference|; columns over time."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    starts = window_starts(frames, [episode], 1, model.block_size)
    if len(starts) == 0:
        raise ValueError(f"episode {episode} is shorter than one block of {model.block_size} frames")
    pick = starts[torch.linspace(0, len(starts) - 1, min(num_columns, len(starts))).round().long()]
    tokens, actions, states = gather_windows(model, latents, frames, pick, 1)
    preds, _ = model.dynamics([t[:, :1] for t in tokens], actions, states[:, :1])
    decoded = model.decode(dict(zip(model.image_keys, preds, strict=True)), model.image_keys)
    rows = len(model.image_keys) * 3
    fig, axes = plt.subplots(rows, len(pick), figsize=(1.6 * len(pick), 1.6 * rows), squeeze=False)
    for ki, key in enumerate(model.image_keys):
        gt = frames.images(key, pick + model.block_size)
        pred = decoded[key]
        if pred.shape[-2:] != gt.shape[-2:]:
            gt = torch.nn.functional.interpolate(gt, size=pred.shape[-2:], mode="bilinear")
        diff = (pred - gt).abs().mean(1, keepdim=True).expand(-1, 3, -1, -1).clamp(0, 1)
        for r, (label, imgs) in enumerate((("GT", gt), ("pred", pred), ("|diff|", diff))):
            for c in range(len(pick)):
                ax = axes[ki * 3 + r, c]
                ax.imshow(imgs[c].permute(1, 2, 0).clamp(0, 1).cpu().numpy())
                ax.set_xticks([])
                ax.set_yticks([])
                if c == 0:
                    ax.set_ylabel(f"{key.split('.')[-1]}\n{label}", fontsize=7)
                if ki == 0 and r == 0:
                    ax.set_title(f"t={int(frames.frame_index[pick[c]]) + model.block_size}", fontsize=7)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
