"""Throughput of the ViTaL simulation benchmark: env steps per second and dataset recording time.

    python benchmarks/bench_env.py                       # full run (targets: >= 250 steps/s, < 120 s)
    python benchmarks/bench_env.py --steps=300 --episodes=10

Steps/s: one process pinned to one core, scripted expert actions, all three images rendered at
`--image_size`; reported as wall-clock and as process CPU time (the host may be shared). Recording: the
`lerobot-vital-record-sim` pipeline (workers + LeRobotDataset writer) for `--episodes` wipe episodes of
150 steps each (success does not end them), timed end to end. Writes JSON to benchmarks/results/.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")


def bench_steps(task: str, steps: int, image_size: int) -> dict:
    from lerobot_vital.envs.experts import ScriptedExpert
    from lerobot_vital.envs.vital_sim_env import VitalSimEnv

    env = VitalSimEnv(task, image_size=image_size)
    obs, _ = env.reset(seed=0)
    expert = ScriptedExpert(env, "good", seed=0)
    expert.reset()
    env.step(expert.act(obs))  # renderer and caches warm
    episode, done = 0, 0
    wall, cpu = time.perf_counter(), time.process_time()
    while done < steps:
        obs, _, terminated, truncated, _ = env.step(expert.act(obs))
        done += 1
        if terminated or truncated:
            episode += 1
            obs, _ = env.reset(seed=episode)
            expert = ScriptedExpert(env, "good", seed=episode)
            expert.reset()
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    env.close()
    return {"task": task, "steps": steps, "wall_steps_per_s": steps / wall, "cpu_steps_per_s": steps / cpu}


def bench_record(episodes: int, workers: int, image_size: int) -> dict:
    from lerobot_vital.scripts.record_sim import RecordSimConfig, record

    with tempfile.TemporaryDirectory() as tmp:
        cfg = RecordSimConfig(
            task="wipe",
            num_episodes=episodes,
            episode_length=150,
            stop_on_success=False,
            image_size=image_size,
            workers=workers,
            root=str(Path(tmp) / "ds"),
            repo_id="local/bench_vital_sim",
        )
        load_before = os.getloadavg()
        start = time.perf_counter()
        record(cfg)
        seconds = time.perf_counter() - start
        size_mb = sum(p.stat().st_size for p in Path(cfg.root).rglob("*") if p.is_file()) / 2**20
    return {
        "episodes": episodes,
        "steps_per_episode": 150,
        "workers": workers,
        "seconds": seconds,
        "size_mb": size_mb,
        "load_avg_before": load_before,
        "load_avg_after": os.getloadavg(),
    }


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--steps", type=int, default=1500, help="env steps timed per task")
    parser.add_argument("--episodes", type=int, default=100, help="episodes recorded (0 skips recording)")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--image_size", type=int, default=96)
    parser.add_argument("--core", type=int, default=0, help="CPU core the step benchmark is pinned to")
    parser.add_argument("--out", default=str(Path(__file__).parent / "results" / "bench_env.json"))
    args = parser.parse_args()

    allowed = os.sched_getaffinity(0)
    load_before = os.getloadavg()
    os.sched_setaffinity(0, {args.core})
    steps = [bench_steps(task, args.steps, args.image_size) for task in ("wipe", "insertion", "pipette")]
    os.sched_setaffinity(0, allowed)
    print(f"load average before: {load_before}, now: {os.getloadavg()} (on {os.cpu_count()} CPUs)")
    print(f"\nenv steps/s, one core, 3 images at {args.image_size}x{args.image_size} (target >= 250)")
    print(f"{'task':<10} {'wall steps/s':>13} {'cpu steps/s':>12}")
    for row in steps:
        print(f"{row['task']:<10} {row['wall_steps_per_s']:>13.1f} {row['cpu_steps_per_s']:>12.1f}")
    recording = None
    if args.episodes > 0:
        recording = bench_record(args.episodes, args.workers, args.image_size)
        print(
            f"\nrecording {recording['episodes']} x 150-step wipe episodes, {args.workers} workers (target < 120 s)"
        )
        print(f"{'seconds':>8} {'dataset MB':>11}")
        print(f"{recording['seconds']:>8.1f} {recording['size_mb']:>11.1f}")
    result = {
        "host": {
            "cpus": os.cpu_count(),
            "affinity": sorted(allowed),
            "platform": platform.platform(),
            "load_avg": os.getloadavg(),
            "load_avg_before": load_before,
        },
        "image_size": args.image_size,
        "steps": steps,
        "recording": recording,
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=2))
    print(f"\nwrote {args.out}")


if __name__ == "__main__":
    main()
