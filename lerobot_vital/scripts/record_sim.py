"""Record LeRobotDataset v3 demonstrations (or policy rollouts) on the ViTaL simulation benchmark.

    lerobot-vital-record-sim --task=wipe --num_episodes=100 --workers=2 --root=data/vital_wipe

Episodes are simulated in parallel worker processes and written in episode order by the main process.
Episode `e` is fully determined by (`seed`, `e`): its goal, contact quality and scene randomisation, so an
interrupted run resumes where it stopped (`--resume=true`, the default) and produces the same dataset.

Features: `observation.images.{front,wrist,gelsight}` (S, S, 3) uint8 stored as images (PNG in parquet;
`--use_videos=true` for MP4), `observation.state` (8,), `action` (7,), `label.contact_state` int64 (1,),
`label.progress` float32 (1,) and the instruction as the task string. Per-episode labels (goal, visual /
contact success, contact quality, source) go to `meta/vital_episode_labels.jsonl` in the dataset root.
"""

from __future__ import annotations

import json
import logging
import multiprocessing as mp
import os
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

import draccus
import numpy as np
from tqdm import tqdm

from lerobot_vital.envs.experts import DEFAULT_QUALITY_MIX, validate_quality_mix
from lerobot_vital.envs.tasks import DEFAULT_EPISODE_LENGTH, GOALS, TASKS

LABELS_FILE = "meta/vital_episode_labels.jsonl"
CAMERAS = ("front", "wrist", "gelsight")


@dataclass
class RecordSimConfig:
    """Options of `lerobot-vital-record-sim`.

    Attributes:
        task: `wipe`, `insertion` or `pipette`.
        goal: a goal of the task, or `random` (goals alternate per episode, so the two modes are balanced).
        num_episodes: total episodes the dataset should hold (a resumed run records the missing ones).
        quality_mix: fractions of each expert contact quality, e.g. `{good: 0.6, too_light: 0.4}`;
            empty uses the task default (wipe: good/too_light/partial, insertion: good/misaligned,
            pipette: good/too_light/too_hard/too_early; `wrong_goal` is available for every task).
        image_size: side of the square front, wrist and tactile images.
        episode_length: step limit; None uses the task default.
        seed: base seed; episode e uses seed * 1_000_003 + e.
        root: dataset directory (default `outputs/vital_sim/<repo_id>`).
        repo_id: dataset repo id (also the Hub id with `--push_to_hub=true`).
        workers: simulation processes (1 runs in the main process).
        use_videos: store cameras as MP4 videos instead of images (smaller, slower to write and read).
        resume: continue an existing dataset at `root`; false refuses to touch an existing one.
        push_to_hub: upload the finalised dataset to the Hub as `repo_id`.
        policy_path: record rollouts of this pretrained LeRobot policy instead of the scripted expert.
        policy_device: torch device for `policy_path` rollouts.
        stop_on_success: end episodes when `is_success` is reached (the env terminates there).
    """

    task: str = "wipe"
    goal: str = "random"
    num_episodes: int = 50
    quality_mix: dict[str, float] = field(default_factory=dict)
    image_size: int = 96
    episode_length: int | None = None
    seed: int = 0
    root: str | None = None
    repo_id: str = "local/vital_sim_wipe"
    workers: int = 2
    use_videos: bool = False
    resume: bool = True
    push_to_hub: bool = False
    policy_path: str | None = None
    policy_device: str = "cpu"
    stop_on_success: bool = True

    def __post_init__(self):
        if self.task not in TASKS:
            raise ValueError(f"task={self.task!r}: expected one of {TASKS}")
        if self.goal != "random" and self.goal not in GOALS[self.task]:
            raise ValueError(f"goal={self.goal!r}: expected 'random' or one of {GOALS[self.task]}")
        if self.num_episodes < 1:
            raise ValueError(f"num_episodes={self.num_episodes}: must be >= 1")
        if self.workers < 1:
            raise ValueError(f"workers={self.workers}: must be >= 1")
        self.quality_mix = validate_quality_mix(self.task, self.quality_mix or DEFAULT_QUALITY_MIX[self.task])
        if self.episode_length is None:
            self.episode_length = DEFAULT_EPISODE_LENGTH[self.task]
        if self.policy_path is not None and not Path(self.policy_path).is_dir():
            raise FileNotFoundError(f"policy_path={self.policy_path!r} is not a directory")
        if self.root is None:
            self.root = str(Path("outputs/vital_sim") / self.repo_id)


def dataset_features(image_size: int, use_videos: bool) -> dict:
    """LeRobotDataset feature spec of the recorded datasets."""
    s = image_size
    dtype = "video" if use_videos else "image"
    features = {
        f"observation.images.{cam}": {
            "dtype": dtype,
            "shape": (s, s, 3),
            "names": ["height", "width", "channels"],
        }
        for cam in CAMERAS
    }
    features["observation.state"] = {
        "dtype": "float32",
        "shape": (8,),
        "names": ["x", "y", "z", "qw", "qx", "qy", "qz", "gripper_width"],
    }
    features["action"] = {
        "dtype": "float32",
        "shape": (7,),
        "names": ["dx", "dy", "dz", "droll", "dpitch", "dyaw", "gripper"],
    }
    features["label.contact_state"] = {"dtype": "int64", "shape": (1,), "names": None}
    features["label.progress"] = {"dtype": "float32", "shape": (1,), "names": None}
    return features


def episode_plan(cfg: RecordSimConfig, episode_index: int) -> dict:
    """Deterministic (seed, goal, quality) of one episode."""
    seed = cfg.seed * 1_000_003 + episode_index
    rng = np.random.default_rng(seed)
    goals = GOALS[cfg.task]
    goal = goals[episode_index % 2] if cfg.goal == "random" else cfg.goal
    names, fractions = zip(*cfg.quality_mix.items(), strict=True)
    quality = str(rng.choice(names, p=np.asarray(fractions))) if cfg.policy_path is None else "policy"
    return {"episode_index": episode_index, "seed": seed, "goal": goal, "quality": quality}


# --- worker side --------------------------------------------------------------------------------------
_WORKER: dict = {}


def _worker_init(cfg: RecordSimConfig) -> None:
    from lerobot_vital.envs.vital_sim_env import VitalSimEnv

    if cfg.policy_path is not None:
        import torch

        torch.set_num_threads(1)

    _WORKER["cfg"] = cfg
    _WORKER["env"] = VitalSimEnv(cfg.task, cfg.goal, cfg.image_size, cfg.episode_length)
    if cfg.policy_path is not None:
        _WORKER["policy"] = _load_policy(cfg.policy_path, cfg.policy_device)


def _load_policy(path: str, device: str):
    """(policy, preprocessor, postprocessor) of a pretrained LeRobot policy directory."""
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.policies.factory import get_policy_class, make_pre_post_processors

    config = PreTrainedConfig.from_pretrained(path)
    config.device = device
    policy = get_policy_class(config.type).from_pretrained(path, config=config)
    policy.eval()
    pre, post = make_pre_post_processors(
        policy_cfg=config,
        pretrained_path=path,
        preprocessor_overrides={"device_processor": {"device": device}},
    )
    return policy, pre, post


def _policy_action(observation: dict, instruction: str) -> np.ndarray:
    import torch
    from lerobot.envs.utils import preprocess_observation

    policy, pre, post = _WORKER["policy"]
    batch = preprocess_observation(
        {
            "pixels": {k: v[None] for k, v in observation["pixels"].items()},
            "agent_pos": observation["agent_pos"][None],
        }
    )
    batch["task"] = [instruction]
    with torch.inference_mode():
        action = post(policy.select_action(pre(batch)))
    return action.squeeze(0).cpu().numpy().astype(np.float32)


def record_episode(plan: dict) -> dict:
    """Simulate one planned episode in this worker; returns per-frame arrays and episode labels."""
    from lerobot_vital.envs.experts import ScriptedExpert

    cfg: RecordSimConfig = _WORKER["cfg"]
    env = _WORKER["env"]
    obs, info = env.reset(seed=plan["seed"], options={"goal": plan["goal"]})
    expert = None
    if cfg.policy_path is None:
        expert = ScriptedExpert(env, plan["quality"], seed=plan["seed"])
        expert.reset()
    else:
        _WORKER["policy"][0].reset()
    frames = {f"observation.images.{cam}": [] for cam in CAMERAS}
    frames.update({"observation.state": [], "action": [], "label.contact_state": [], "label.progress": []})
    for _ in range(cfg.episode_length):
        action = expert.act(obs) if expert is not None else _policy_action(obs, env.task_description)
        for cam in CAMERAS:
            frames[f"observation.images.{cam}"].append(obs["pixels"][cam])
        frames["observation.state"].append(obs["agent_pos"])
        frames["action"].append(np.asarray(action, np.float32))
        frames["label.contact_state"].append(np.array([info["contact_state"]], np.int64))
        frames["label.progress"].append(np.array([info["progress"]], np.float32))
        obs, _, terminated, truncated, info = env.step(action)
        if (terminated and cfg.stop_on_success) or truncated:
            break
    labels = {
        "episode_index": plan["episode_index"],
        "goal": plan["goal"],
        "task": env.task_description,
        "quality": plan["quality"],
        "source": "expert" if expert is not None else "policy",
        "visual_success": bool(info["visual_success"]),
        "contact_success": bool(info["contact_success"]),
        "is_success": bool(info["is_success"]),
        "final_progress": float(info["progress"]),
        "length": len(frames["action"]),
        "seed": plan["seed"],
    }
    if cfg.policy_path is not None:
        labels["policy_path"] = cfg.policy_path
    return {"frames": {k: np.stack(v) for k, v in frames.items()}, "labels": labels}


# --- main side ----------------------------------------------------------------------------------------
def _open_dataset(cfg: RecordSimConfig):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = Path(cfg.root)
    if (root / "meta" / "info.json").exists():
        if not cfg.resume:
            raise FileExistsError(
                f"root={str(root)!r} already holds a dataset; pass --resume=true to extend it"
            )
        dataset = LeRobotDataset.resume(cfg.repo_id, root=root)
        expected = dataset_features(cfg.image_size, cfg.use_videos)
        missing = [k for k in expected if k not in dataset.meta.features]
        if missing:
            raise ValueError(
                f"root={str(root)!r} holds a dataset without features {missing}: not a vital_sim one"
            )
        return dataset, dataset.meta.total_episodes
    if root.exists() and any(root.iterdir()):
        raise FileExistsError(f"root={str(root)!r} exists, is not empty and holds no dataset")
    dataset = LeRobotDataset.create(
        repo_id=cfg.repo_id,
        fps=25,
        features=dataset_features(cfg.image_size, cfg.use_videos),
        root=root,
        robot_type="vital_sim_gripper",
        use_videos=cfg.use_videos,
    )
    return dataset, 0


def _sync_labels(path: Path, num_done: int) -> None:
    """Drop label lines of episodes the dataset does not hold (an interrupted run's last episode)."""
    if not path.exists():
        return
    lines = [ln for ln in path.read_text().splitlines() if ln.strip()]
    kept = [ln for ln in lines if json.loads(ln)["episode_index"] < num_done]
    path.write_text("".join(ln + "\n" for ln in kept))


def write_episode(dataset, episode: dict) -> None:
    frames, task = episode["frames"], episode["labels"]["task"]
    for t in range(len(frames["action"])):
        dataset.add_frame({key: value[t] for key, value in frames.items()} | {"task": task})
    dataset.save_episode()


def record(cfg: RecordSimConfig) -> Path:
    """Record the dataset described by `cfg`; returns its root."""
    dataset, done = _open_dataset(cfg)
    labels_path = Path(cfg.root) / LABELS_FILE
    _sync_labels(labels_path, done)
    plans = [episode_plan(cfg, e) for e in range(done, cfg.num_episodes)]
    progress = tqdm(total=cfg.num_episodes, initial=done, desc=f"record {cfg.task}", unit="ep")
    try:
        if cfg.workers == 1:
            _worker_init(cfg)
            results = (record_episode(p) for p in plans)
            for episode in results:
                _save(dataset, episode, labels_path, progress)
        else:
            context = mp.get_context("forkserver" if os.name == "posix" else "spawn")
            if os.name == "posix":  # import the simulator once in the fork server, not in every worker
                context.set_forkserver_preload(["lerobot_vital.envs.vital_sim_env"])
            with context.Pool(cfg.workers, initializer=_worker_init, initargs=(cfg,)) as pool:
                pending: deque = deque()
                queue = iter(plans)
                for plan in queue:  # keep at most 2 episodes per worker in flight (bounded memory)
                    pending.append(pool.apply_async(record_episode, (plan,)))
                    if len(pending) >= 2 * cfg.workers:
                        _save(dataset, pending.popleft().get(), labels_path, progress)
                while pending:
                    _save(dataset, pending.popleft().get(), labels_path, progress)
    finally:
        progress.close()
        dataset.finalize()
    if cfg.push_to_hub:
        dataset.push_to_hub()
    return Path(cfg.root)


def _save(dataset, episode: dict, labels_path: Path, progress: tqdm) -> None:
    write_episode(dataset, episode)
    labels_path.parent.mkdir(parents=True, exist_ok=True)
    with labels_path.open("a") as f:
        f.write(json.dumps(episode["labels"]) + "\n")
    progress.update(1)
    progress.set_postfix(success=episode["labels"]["is_success"], quality=episode["labels"]["quality"])


def main(args: list[str] | None = None) -> None:
    logging.basicConfig(level=logging.INFO)
    cfg = draccus.parse(config_class=RecordSimConfig, args=args)
    root = record(cfg)
    logging.info("dataset written to %s", root)


if __name__ == "__main__":
    main()
