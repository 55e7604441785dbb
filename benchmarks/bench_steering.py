"""Runtime per steering stage and mode (the paper's Table 3), on this machine.

Builds the simulated experiment's architectures (base diffusion policy, sim world model, progress and
tactile-alignment verifiers) with random weights unless trained checkpoints are given, runs each mode for
a few steering steps on one observation, and reports the median milliseconds per stage.

    python benchmarks/bench_steering.py [--device cuda] [--steps 5] [--base_policy PATH --world_model PATH ...]
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

import torch

from lerobot_vital.experiment.base_policy import make_sim_diffusion_config, save_untrained_policy
from lerobot_vital.steering.timing import STAGES, machine_description

MODES = ("base", "visual_lookahead", "tactile_sampling", "tactile_guidance", "naive_fusion", "vital")
#: (row, mode, lookahead horizon, lookahead_actions): every mode as the paper runs it, visual lookahead over
#: 8 steps, the two visual-lookahead modes with the candidates' planned second chunks, and ViTaL recording
#: every step for rerun (``--policy.rerun_path``: its cost is in the wall time, after the stages)
ROWS = (
    *((mode, mode, 16, "requery") for mode in MODES),
    ("visual_lookahead_8", "visual_lookahead", 8, "requery"),
    ("visual_lookahead_planned", "visual_lookahead", 16, "planned"),
    ("vital_planned", "vital", 16, "planned"),
    ("vital_recorded", "vital", 16, "requery"),
)
PLAN = Path(__file__).parents[1] / "configs" / "phase_plans" / "wipe.yaml"


def _random_base_policy(directory: Path, image_size: int) -> Path:
    return save_untrained_policy(make_sim_diffusion_config(image_size, device="cpu"), directory)


def _components(args):
    from lerobot_vital.verifiers import (
        TactileAlignmentConfig,
        TactileAlignmentVerifier,
        VitalProgressConfig,
        VitalProgressRewardModel,
        load_tactile_verifier,
        load_visual_verifier,
    )
    from lerobot_vital.world_model import VitalWorldModel, VitalWorldModelConfig, load_world_model

    wm = load_world_model(args.world_model) if args.world_model else VitalWorldModel(VitalWorldModelConfig())
    if args.visual_verifier:
        visual = load_visual_verifier(args.visual_verifier)
    else:
        visual = VitalProgressRewardModel(VitalProgressConfig(image_size=args.image_size))
    if args.tactile_verifier:
        tactile = load_tactile_verifier(args.tactile_verifier)
    else:
        with torch.no_grad():
            obs = {
                k: torch.rand(1, 3, args.image_size, args.image_size)
                for k in (*wm.camera_keys, wm.tactile_key)
            }
            obs["observation.state"] = torch.zeros(1, 8)
            dim = wm.encode(obs)[wm.tactile_key].shape[-1]
        tactile = TactileAlignmentVerifier(TactileAlignmentConfig(latent_dim=dim))
    return wm.eval(), visual.eval(), tactile.eval()


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--device", default="cpu")
    parser.add_argument(
        "--steps", type=int, default=5, help="timed steering steps per mode (after 1 warm-up)"
    )
    parser.add_argument("--num_candidates", type=int, default=10)
    parser.add_argument("--image_size", type=int, default=64)
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0 = torch default)")
    parser.add_argument(
        "--base_policy", default=None, help="trained base policy dir (default: random weights)"
    )
    parser.add_argument("--world_model", default=None)
    parser.add_argument("--visual_verifier", default=None)
    parser.add_argument("--tactile_verifier", default=None)
    parser.add_argument("--out", default=str(Path(__file__).parent / "results" / "steering_runtime.json"))
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)

    from lerobot_vital import VitalSteeredConfig, VitalSteeredPolicy

    tmp = tempfile.TemporaryDirectory()
    base = args.base_policy or str(_random_base_policy(Path(tmp.name), args.image_size))
    wm, visual, tactile = _components(args)
    s = args.image_size
    gen = torch.Generator().manual_seed(0)
    batch = {
        "observation.images.front": torch.randn(1, 3, s, s, generator=gen),
        "observation.images.wrist": torch.randn(1, 3, s, s, generator=gen),
        "observation.images.gelsight": torch.rand(1, 3, s, s, generator=gen),
        "observation.state": torch.rand(1, 8, generator=gen) * 2 - 1,
        "task": ["wipe the orange marks"],
    }
    batch = {k: v.to(args.device) if torch.is_tensor(v) else v for k, v in batch.items()}
    rows = []
    for mode, real_mode, horizon, actions in ROWS:
        cfg = VitalSteeredConfig(
            base_policy_path=base,
            mode=real_mode,
            lookahead_horizon=horizon,
            lookahead_actions=actions,
            phase_plan_path=str(PLAN),
            num_candidates=args.num_candidates,
            device=args.device,
            push_to_hub=False,
            rerun_path=str(Path(tmp.name) / f"{mode}.rrd") if mode.endswith("_recorded") else None,
        )
        policy = VitalSteeredPolicy(
            cfg,
            world_model=wm.to(args.device),
            visual_verifier=visual.to(args.device),
            tactile_verifier=tactile.to(args.device),
        )
        with torch.inference_mode():
            policy.predict_action_chunk(batch)  # warm-up
            policy.trace.clear()
            start = time.perf_counter()
            for _ in range(args.steps):
                policy.predict_action_chunk(batch)
            wall = (time.perf_counter() - start) / args.steps * 1000
        med = {k: statistics.median(r["timing_ms"][k] for r in policy.trace) for k in STAGES}
        rows.append(
            {
                "mode": mode,
                "horizon": horizon if "visual" in real_mode or real_mode in ("naive_fusion", "vital") else 8,
                **med,
                "wall_ms": wall,
            }
        )
    header = ["mode", *STAGES, "wall_ms"]
    print(" | ".join(f"{h:>20}" for h in header))
    for r in rows:
        print(" | ".join([f"{r['mode']:>20}", *[f"{r[k]:>20.1f}" for k in (*STAGES, "wall_ms")]]))
    out = {
        "device": machine_description(torch.get_num_threads(), args.device),
        "cuda_device": torch.cuda.get_device_name() if args.device.startswith("cuda") else None,
        "num_candidates": args.num_candidates,
        "image_size": s,
        "weights": "trained" if args.world_model else "random",
        "rows": rows,
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=2))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
