"""``lerobot-vital-eval-world-model``: the paper's sliding-window evaluation on held-out episodes.

    lerobot-vital-eval-world-model --model_path outputs/wm_sim/pretrained_model \
        --dataset_root data/vital_sim --output_dir outputs/wm_sim/eval

Writes ``metrics.json``, prints a table (model vs. copy-last-frame) and saves ``rollout.png``. With
``--branches`` (candidate sets recorded with their branches, ``lerobot-vital-record-candidates``) it also
reports how much of what differs between one steering step's candidates the model imagines
(:func:`~lerobot_vital.world_model.evaluation.sibling_r2`), in ``metrics.json`` under ``siblings``.
"""

import json
from dataclasses import dataclass, field
from pathlib import Path

import draccus
import torch

from lerobot_vital.scripts._cli import run_cli
from lerobot_vital.world_model.cache import (
    FRAMES_DIR,
    CacheConfig,
    FrameCache,
    build_frame_cache,
    build_latent_cache,
    load_latent_cache,
)
from lerobot_vital.world_model.evaluation import (
    latent_rollout_errors,
    paired_differences,
    rollout_figure,
    sibling_r2,
    sliding_window_image_metrics,
)
from lerobot_vital.world_model.model import load_world_model
from lerobot_vital.world_model.pipeline import open_dataset
from lerobot_vital.world_model.trainer import split_episodes


@dataclass
class EvalWorldModelConfig:
    """Evaluate a saved world model on held-out episodes of a LeRobotDataset."""

    #: directory written by the training command (``<output_dir>/pretrained_model``) or a Hub id.
    model_path: str = "outputs/world_model/pretrained_model"
    dataset_root: str = "data/vital_sim"
    repo_id: str = "local/vital_sim"
    output_dir: str = "outputs/world_model/eval"
    cache: CacheConfig = field(default_factory=CacheConfig)
    #: episodes to evaluate; empty = the held-out split recorded in the model card's training info
    #: (``train_info.json`` beside the model), else ``num_val_episodes`` chosen with ``seed``.
    episodes: list[int] = field(default_factory=list)
    num_val_episodes: int = 30
    seed: int = 42
    #: chunks of the recursive latent rollout compared with the copy-last-frame baseline.
    rollout_chunks: int = 2
    #: at most this many sliding windows (0 = all).
    max_windows: int = 512
    #: compute FID (needs Inception-V3 weights offline; reported as null otherwise).
    fid: bool = True
    #: GelSight light azimuths (R, G, B) and elevation, degrees, for photometric stereo.
    light_azimuths: list[float] = field(default_factory=lambda: [90.0, 210.0, 330.0])
    light_elevation: float = 45.0
    #: output_dir of another model's evaluation on the same episodes and windows (for example the
    #: tactile-only ablation): writes comparison.json, this model minus that one per window, mean ± s.e.
    compare_to: str | None = None
    #: candidate sets recorded with their branches (files or directories): also report ``sibling_r2``,
    #: the share of the between-candidate differences of each key the model predicts from the actions.
    branches: list[str] = field(default_factory=list)


def format_sibling_table(siblings: dict, keys: list[str]) -> str:
    """Per key and block: the real between-candidate spread, the predicted one and the R2."""
    blocks = sorted({int(k.split("/")[1]) for k in siblings if k.startswith("sibling_r2/")})
    lines = [
        f"between-candidate differences, {int(siblings['num_candidates'])} candidates of "
        f"{int(siblings['num_steps'])} steps (R2 1 = all imagined, 0 = every candidate imagined alike)",
        f"{'key':40s} {'block':>5s} {'real rms':>9s} {'pred rms':>9s} {'R2':>7s}",
    ]
    for key in keys:
        for h in blocks:
            lines.append(
                f"{key:40s} {h:5d} {siblings[f'sibling_rms/{h}/{key}']:9.4f} "
                f"{siblings[f'pred_rms/{h}/{key}']:9.4f} {siblings[f'sibling_r2/{h}/{key}']:7.3f}"
            )
    return "\n".join(lines)


def format_table(results: dict) -> str:
    """Model against copy-last-frame, one row per metric, with the standard error over windows."""
    names = sorted(n for n in set(results["model"]) | set(results["copy_last"]) if not n.endswith("_se"))

    def cell(res: dict, n: str) -> str:
        if res.get(n) is None:
            return "n/a"
        se = res.get(f"{n}_se")
        return f"{res[n]:.4f}" + ("" if se is None else f" ± {se:.4f}")

    lines = [f"{'metric':48s} {'model':>18s} {'copy-last':>18s}", "-" * 86]
    for n in names:
        lines.append(f"{n:48s} {cell(results['model'], n):>18s} {cell(results['copy_last'], n):>18s}")
    return "\n".join(lines)


@draccus.wrap()
def evaluate(cfg: EvalWorldModelConfig) -> dict:
    torch.manual_seed(cfg.seed)
    branches = None
    if cfg.branches:  # read and checked first: before the long evaluation
        from lerobot_vital.verifiers.candidates import load_branches

        branches = load_branches(cfg.branches)
    model = load_world_model(cfg.model_path)
    mc = model.config
    dataset = open_dataset(cfg.dataset_root, cfg.repo_id)
    root = Path(cfg.cache.cache_dir) if cfg.cache.cache_dir else Path(cfg.dataset_root) / "vital_cache"
    build_frame_cache(dataset, root, mc.image_keys, mc.state_key, mc.action_key, mc.image_size, cfg.cache)
    frames = FrameCache(root / FRAMES_DIR)
    episodes = list(cfg.episodes)
    info_file = Path(cfg.model_path).parent / "train_info.json"
    if not episodes and info_file.is_file():
        episodes = json.loads(info_file.read_text()).get("val_episodes", [])
    if not episodes:
        _, episodes = split_episodes(frames.episode_index, cfg.num_val_episodes, cfg.seed)
    latents = load_latent_cache(build_latent_cache(model, frames, root, cfg.cache))
    windows: dict = {}
    results = sliding_window_image_metrics(
        model,
        latents,
        frames,
        episodes,
        cfg.max_windows,
        seed=cfg.seed,
        compute_fid=cfg.fid,
        light_azimuths=tuple(cfg.light_azimuths),
        light_elevation=cfg.light_elevation,
        per_window=windows,
    )
    results["latent_rollout"] = latent_rollout_errors(
        model, latents, frames, episodes, cfg.rollout_chunks, cfg.max_windows
    )
    results["episodes"] = episodes
    if branches is not None:
        results["siblings"] = {"branches": list(cfg.branches), **sibling_r2(model, branches)}
    out = Path(cfg.output_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / "metrics.json").write_text(json.dumps(results, indent=2))
    (out / "windows.json").write_text(json.dumps({"episodes": episodes, **windows}))
    rollout_figure(model, latents, frames, episodes[0], out / "rollout.png")
    print(format_table(results))
    lr = results["latent_rollout"]
    for h in range(1, cfg.rollout_chunks + 1):
        print(
            f"latent MSE after {h} chunk(s): model {lr[f'latent_mse/{h}']:.4f}  copy-last "
            f"{lr[f'copy_mse/{h}']:.4f}  improvement {100 * lr[f'improvement/{h}']:.1f}%"
        )
    if cfg.branches:
        print(format_sibling_table(results["siblings"], [*model.image_keys, "state"]))
    if cfg.compare_to:
        other = Path(cfg.compare_to) / "windows.json"
        if not other.is_file():
            raise FileNotFoundError(f"compare_to: {other} not found (evaluate that model first)")
        theirs = json.loads(other.read_text())
        if theirs.get("episodes") != episodes:
            raise ValueError(f"compare_to: {other} was evaluated on other episodes: {theirs.get('episodes')}")
        comparison = paired_differences(windows["model"], theirs["model"])
        (out / "comparison.json").write_text(
            json.dumps({"compare_to": cfg.compare_to, **comparison}, indent=2)
        )
        print(f"this model minus {cfg.compare_to}, paired over windows (mean ± s.e.):")
        for name, d in comparison.items():
            print(f"  {name:46s} {d['mean']:+.4f} ± {d['se']:.4f}")
    print(f"wrote {out / 'metrics.json'} and {out / 'rollout.png'}")
    return results


def main() -> None:
    run_cli(evaluate, "lerobot-vital-eval-world-model")


if __name__ == "__main__":
    main()
