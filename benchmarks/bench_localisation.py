"""Does the base policy's image encoder see where the object is? A linear probe of its keypoints.

For each given LeRobot diffusion-policy directory, this resets the simulated benchmark from fixed seeds,
encodes the first frame of every camera with the policy's own ResNet and spatial softmax (its eval-time
centre crop, and its training-time random crop), and fits a ridge regression from the keypoints to the
object's start position on two thirds of the resets; it reports the median error on the rest, next to
always answering the mean position. An error near that baseline means the features hold little of where
the object is; a small error under the centre crop but a large one under the random crop means the
training-time augmentation hides it from the policy while it learns. It also runs the policy's first
action chunk from the first ``--chunk_resets`` resets and reports the median cosine between the chunk's mean
horizontal motion and the direction from the gripper to the object (near 1: the chunk heads for the
object), next to that of always heading where the object usually is (what a chunk that ignores the
images scores at best). ``--target=marks`` (wiping) probes instead the centre of each side's marks, as
drawn at reset (``camera/crop:black`` and ``:orange``): does the encoder see where the ink is?

    python benchmarks/bench_localisation.py --task=insertion --policy_path <run>/checkpoints/004000/pretrained_model
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--policy_path", nargs="+", required=True, help="LeRobot diffusion policy directories"
    )
    parser.add_argument("--task", default="insertion")
    parser.add_argument(
        "--target",
        choices=("object", "marks"),
        default="object",
        help="what to locate: the object's start position, or (wipe) the centre of each side's marks",
    )
    parser.add_argument("--resets", type=int, default=300, help="env resets (two thirds fit the probe)")
    parser.add_argument("--seed", type=int, default=300000, help="first env seed")
    parser.add_argument("--ridge", type=float, default=1.0)
    parser.add_argument("--chunk_resets", type=int, default=40, help="resets whose first chunk is run")
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    parser.add_argument("--out", default=str(Path(__file__).parent / "results" / "localisation.json"))
    args = parser.parse_args()
    if args.target == "marks" and args.task != "wipe":
        parser.error(f"--target=marks: task {args.task!r} has no marks (use --task=wipe)")
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)

    from lerobot_vital.envs.tasks import GOALS
    from lerobot_vital.envs.vital_sim_env import VitalSimEnv
    from lerobot_vital.experiment.diagnostics import (
        image_features,
        load_policy_dir,
        probe_position,
        write_policy_results,
    )
    from lerobot_vital.scripts.record_sim import observation_batch

    results, started, envs = {}, time.perf_counter(), {}
    for path in args.policy_path:
        policy, pre, post, size = load_policy_dir(path)
        if policy.config.type != "diffusion":
            raise ValueError(f"--policy_path {path}: a {policy.config.type} policy, expected diffusion")
        cameras, n_act = list(policy.config.image_features), policy.config.n_action_steps
        if size not in envs:
            env = VitalSimEnv(args.task, "random", size)
            resets = []
            for i in range(args.resets):
                obs, _ = env.reset(seed=args.seed + i, options={"goal": GOALS[args.task][i % 2]})
                task = env.unwrapped.task_logic
                tcp, obj = env.unwrapped.data.site("tcp").xpos[:2], task.object_pos()[:2]
                targets = {"": 100 * obj.copy()}
                if args.target == "marks":  # each side's marks, wherever the commanded goal is
                    targets = {
                        f":{g}": 100 * task.marks_centroid(k) for k, g in enumerate(("black", "orange"))
                    }
                resets.append((obs, targets, (obj - tcp).copy()))
            env.close()
            envs[size] = resets
        names = list(envs[size][0][1])
        positions = {n: np.array([t[n] for _, t, _ in envs[size]]) for n in names}
        feats = {(cam, crop): [] for cam in cameras for crop in ("centre", "random")}
        cosines = []
        to_objects = np.array([t for _, _, t in envs[size][: args.chunk_resets]]).reshape(-1, 2)
        usual = to_objects.mean(axis=0) if len(to_objects) else np.zeros(2)  # where the object usually is
        usual_cos = to_objects @ usual / (np.linalg.norm(to_objects, axis=1) * np.linalg.norm(usual) + 1e-9)
        with torch.inference_mode():
            for i, (obs, _, to_object) in enumerate(envs[size]):
                batch = pre(observation_batch(obs, ""))
                for cam, crop in feats:
                    feats[cam, crop].append(image_features(policy, batch, cam, crop == "random")[0].numpy())
                if i < args.chunk_resets:
                    policy.reset()
                    torch.manual_seed(args.seed + i)
                    chunk = [post(policy.select_action(dict(batch)))[0, :2].numpy() for _ in range(n_act)]
                    move = np.mean(chunk, axis=0)
                    norm = np.linalg.norm(move) * np.linalg.norm(to_object) + 1e-9
                    cosines.append(float(move @ to_object / norm))
        results[path] = {
            f"{cam.removeprefix('observation.images.')}/{crop}{n}": probe_position(
                f, positions[n], ridge=args.ridge
            )
            for (cam, crop), f in feats.items()
            for n in names
        } | {
            "first_chunk_cosine_median": float(np.median(cosines)) if cosines else None,
            "usual_direction_cosine_median": float(np.median(usual_cos)) if cosines else None,
        }

    what = "object start position" if args.target == "object" else "centre of each side's marks"
    print(f"\n{args.task}: {what} (cm) from the encoder's keypoints, {args.resets} resets")
    print("| policy | camera / crop | probe median error (cm) | mean-position baseline (cm) |")
    print("|---|---|---|---|")
    for path, rows in results.items():
        for key, r in rows.items():
            if isinstance(r, dict):
                print(f"| {path} | {key} | {r['median_error']:.2f} | {r['mean_baseline_error']:.2f} |")
    print(
        "\n| policy | median cosine, first chunk's motion / direction to the object "
        "| same, always heading where the object usually is |\n|---|---|---|"
    )
    for path, rows in results.items():
        cos, usual = rows["first_chunk_cosine_median"], rows["usual_direction_cosine_median"]
        if cos is not None:
            print(f"| {path} | {cos:+.2f} | {usual:+.2f} |")
    write_policy_results(
        args, args.resets, time.perf_counter() - started, results, ridge=args.ridge, target=args.target
    )


if __name__ == "__main__":
    main()
