"""Record LeRobotDataset v3 demonstrations (or policy rollouts) on the ViTaL simulation benchmark.

    lerobot-vital-record-sim --task=wipe --num_episodes=100 --workers=2 --root=data/vital_wipe

Episodes are simulated in parallel worker processes and appended in episode order by the main process.
Episode `e` is fully determined by (`seed`, `e`): its goal, contact quality and scene randomisation, so an
interrupted run resumes where it stopped (`--resume=true`, the default) and produces the same dataset.

With image storage (the default) each worker also encodes its episode into the rows LeRobot's writer
would store (PNG bytes in parquet) and computes LeRobot's per-episode statistics from the in-memory
frames, so the main process only appends rows and metadata; the files are the same as those of
`LeRobotDataset.add_frame` / `save_episode` (checked by a test). `--use_videos=true` stores MP4 videos
through LeRobot's writer in the main process (slower).

Features: `observation.images.{front,wrist,gelsight}` (S, S, 3) uint8 stored as images (PNG in parquet;
`--use_videos=true` for MP4), `observation.state` (8,), `action` (7,), `label.contact_state` int64 (1,),
`label.progress` float32 (1,) and the instruction as the task string. Per-episode labels (goal, visual /
contact success, contact quality, source) go to `meta/vital_episode_labels.jsonl` in the dataset root.
"""

from __future__ import annotations

import io
import json
import logging
import multiprocessing as mp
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
logger = logging.getLogger(__name__)
FPS = 25
PNG_COMPRESS_LEVEL = 6  # what LeRobotDataset.add_frame uses for `image` features
POSITION_FEATURES = ("index", "episode_index", "task_index")  # set when the episode is appended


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
        commit_every: close the data and metadata files every this many episodes (image storage), so a
            run killed without warning loses at most the episodes since; resuming drops the rest.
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
    commit_every: int = 10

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
        _WORKER["policy"] = load_policy(cfg.policy_path, cfg.policy_device)


def load_policy(path: str, device: str, **overrides):
    """(policy, preprocessor, postprocessor) of a pretrained LeRobot policy directory; ``overrides`` set
    config fields (e.g. ``mode="vital"`` for a steered policy)."""
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.policies.factory import get_policy_class, make_pre_post_processors

    config = PreTrainedConfig.from_pretrained(path)
    config.device = device
    for key, value in overrides.items():
        if not hasattr(config, key):
            raise ValueError(f"policy config of {path} has no field {key!r}")
        setattr(config, key, value)
    policy = get_policy_class(config.type).from_pretrained(path, config=config)
    policy.eval()
    pre, post = make_pre_post_processors(
        policy_cfg=config,
        pretrained_path=path,
        preprocessor_overrides={"device_processor": {"device": device}},
    )
    return policy, pre, post


def observation_batch(observation: dict, instruction: str) -> dict:
    """A LeRobot policy batch (before the preprocessor) from one VitalSimEnv observation."""
    from lerobot.envs.utils import preprocess_observation

    batch = preprocess_observation(
        {
            "pixels": {k: v[None] for k, v in observation["pixels"].items()},
            "agent_pos": observation["agent_pos"][None],
        }
    )
    batch["task"] = [instruction]
    return batch


def _policy_action(observation: dict, instruction: str) -> np.ndarray:
    import torch

    policy, pre, post = _WORKER["policy"]
    with torch.inference_mode():
        action = post(policy.select_action(pre(observation_batch(observation, instruction))))
    return action.squeeze(0).cpu().numpy().astype(np.float32)


def record_episode(plan: dict) -> dict:
    """Simulate one planned episode in this worker.

    Returns the episode labels and either its encoded rows and statistics (`encoded`, image storage) or
    its per-frame arrays (`frames`, video storage, written by LeRobot's writer in the main process).
    """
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
    stacked = {k: np.stack(v) for k, v in frames.items()}
    if cfg.use_videos:
        return {"frames": stacked, "labels": labels}
    features = _WORKER.setdefault("features", full_features(cfg.image_size, use_videos=False))
    return {"encoded": encode_episode(stacked, features, FPS), "labels": labels}


def full_features(image_size: int, use_videos: bool) -> dict:
    """`dataset_features` plus LeRobot's default index features, in the order a dataset's meta holds them."""
    from lerobot.utils.constants import DEFAULT_FEATURES

    return {**dataset_features(image_size, use_videos), **DEFAULT_FEATURES}


def _png_bytes(image: np.ndarray) -> bytes:
    """PNG of an (H, W, 3) uint8 image, encoded as LeRobot's writer encodes image features."""
    from lerobot.datasets.image_writer import image_array_to_pil_image

    buffer = io.BytesIO()
    image_array_to_pil_image(image).save(buffer, format="PNG", compress_level=PNG_COMPRESS_LEVEL)
    return buffer.getvalue()


def _image_stats(images: np.ndarray) -> dict:
    """LeRobot's per-episode statistics of an `image` feature, from (T, H, W, 3) uint8 frames.

    `compute_episode_stats` decodes the PNG files of `sample_indices` frames and feeds their pixels, as
    one (N*H*W, 3) float32 batch, to `RunningQuantileStats`. This does the same for that single batch,
    with the order-independent parts done on the uint8 pixels (min / max per channel, and the quantile
    histograms from per-value counts, which are exact integers), about 4x faster. The float32 means
    are computed exactly as there, so the numbers are identical (checked against LeRobot's writer).
    """
    from lerobot.datasets.compute_stats import (
        RunningQuantileStats,
        auto_downsample_height_width,
        sample_indices,
    )

    index = sample_indices(len(images))
    frames = np.stack([auto_downsample_height_width(images[i].transpose(2, 0, 1)) for i in index])
    frames = np.ascontiguousarray(frames.transpose(0, 2, 3, 1))  # (N, h, w, 3): LeRobot's pixel order
    batch = frames.reshape(-1, 3).astype(np.float32)
    running = RunningQuantileStats()
    running._count = len(batch)
    running._mean = np.mean(batch, axis=0)
    running._mean_of_squares = np.mean(batch**2, axis=0)
    running._min = frames.min(axis=(0, 1, 2)).astype(np.float32)
    running._max = frames.max(axis=(0, 1, 2)).astype(np.float32)
    bins = running._num_quantile_bins
    running._bin_edges = [
        np.linspace(running._min[c] - 1e-10, running._max[c] + 1e-10, bins + 1) for c in range(3)
    ]
    values = np.arange(256, dtype=np.float32)
    running._histograms = []
    for c in range(3):
        counts = np.bincount(frames[..., c].ravel(), minlength=256)
        running._histograms.append(np.histogram(values, bins=running._bin_edges[c], weights=counts)[0])
    stats = running.get_statistics()
    stats["count"] = np.array([len(index)])
    return {k: v if k == "count" else (v / 255.0).reshape(3, 1, 1) for k, v in stats.items()}


def encode_episode(frames: dict, features: dict, fps: int) -> dict:
    """Rows and statistics of one episode as LeRobot's `save_episode` stores them, minus the columns that
    depend on the episode's place in the dataset (`index`, `episode_index`, `task_index`: zeros here,
    filled by `EpisodeAppender`).

    `frames`: (T, ...) arrays per feature of `dataset_features`. Returns {"table": pyarrow.Table with
    PNG-embedded images, "stats": per-feature stats of the position-independent features, "length": T}.
    """
    import datasets
    from lerobot.datasets.compute_stats import compute_episode_stats
    from lerobot.datasets.feature_utils import get_hf_features_from_features

    length = len(frames["action"])
    columns: dict[str, object] = {}
    for key, ft in features.items():
        if key in POSITION_FEATURES:
            columns[key] = np.zeros(length, np.int64)
        elif key == "timestamp":
            columns[key] = np.arange(length) / fps  # float64, as LeRobot's buffer holds it
        elif key == "frame_index":
            columns[key] = np.arange(length, dtype=np.int64)
        else:
            value = frames[key]
            if value.shape[1:] != tuple(ft["shape"]):
                raise ValueError(
                    f"{key}: frames of shape {value.shape[1:]}, the dataset expects {ft['shape']}"
                )
            columns[key] = value.reshape(length) if tuple(ft["shape"]) == (1,) else value
    stats = compute_episode_stats(
        {k: v for k, v in columns.items() if features[k]["dtype"] != "image" and k not in POSITION_FEATURES},
        features,
    )
    rows = {}
    for key in get_hf_features_from_features(features):
        if features[key]["dtype"] == "image":
            stats[key] = _image_stats(columns[key])
            rows[key] = [
                {"bytes": _png_bytes(image), "path": f"frame-{t:06d}.png"}
                for t, image in enumerate(columns[key])
            ]
        else:
            rows[key] = columns[key]
    hf_features = get_hf_features_from_features(features)
    table = datasets.Dataset.from_dict(rows, features=hf_features, split="train").with_format("arrow")[:]
    return {"table": table, "stats": stats, "length": length}


# --- main side ----------------------------------------------------------------------------------------
def _open_dataset(cfg: RecordSimConfig):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = Path(cfg.root)
    if (root / "meta" / "info.json").exists():
        if not cfg.resume:
            raise FileExistsError(
                f"root={str(root)!r} already holds a dataset; pass --resume=true to extend it"
            )
        recover_interrupted_dataset(root)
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
        fps=FPS,
        features=dataset_features(cfg.image_size, cfg.use_videos),
        root=root,
        robot_type="vital_sim_gripper",
        use_videos=cfg.use_videos,
    )
    return dataset, 0


def _readable_parquet(path: Path) -> bool:
    import pyarrow.parquet as pq

    try:
        pq.read_metadata(path)
        return True
    except Exception:  # no footer (the writer never closed it), truncated, empty
        return False


def recover_interrupted_dataset(root: str | Path) -> int | None:
    """Bring a dataset whose recording was killed without finalising back to its last committed episode.

    Parquet files without a footer are moved (not deleted) to ``<root>/interrupted/``, together with
    readable files that hold only episodes past the committed ones; ``info.json`` and ``stats.json`` are
    rewritten from the committed episodes' metadata. Returns the number of episodes kept, or None when the
    dataset was consistent and nothing changed.
    """
    import shutil

    import numpy as np
    import pyarrow as pa
    import pyarrow.parquet as pq
    from lerobot.datasets.compute_stats import aggregate_stats
    from lerobot.datasets.io_utils import load_info, write_info, write_stats
    from lerobot.utils.utils import unflatten_dict

    root = Path(root)
    info = load_info(root)
    meta_files = sorted((root / "meta" / "episodes").glob("chunk-*/file-*.parquet"))
    data_files = sorted((root / "data").glob("chunk-*/file-*.parquet"))
    broken = [f for f in meta_files + data_files if not _readable_parquet(f)]
    tables = [pq.read_table(f) for f in meta_files if f not in broken]
    episodes = pa.concat_tables(tables).to_pylist() if tables else []
    episodes.sort(key=lambda e: e["episode_index"])
    data_ok = {f.relative_to(root) for f in data_files if f not in broken}
    kept = []
    for e in episodes:  # the longest prefix of episodes with metadata and a readable data file
        data = Path(info.data_path.format(chunk_index=e["data/chunk_index"], file_index=e["data/file_index"]))
        if e["episode_index"] != len(kept) or data not in data_ok:
            break
        kept.append(e)
    if not broken and len(kept) == info.total_episodes == len(episodes):
        return None
    used = {
        Path(info.data_path.format(chunk_index=e["data/chunk_index"], file_index=e["data/file_index"]))
        for e in kept
    }
    keep_meta = {(e["meta/episodes/chunk_index"], e["meta/episodes/file_index"]) for e in kept}
    stale = set(broken)
    stale |= {root / f for f in data_ok if f not in used}
    for f in meta_files:
        if f not in broken and (int(f.parent.name[6:]), int(f.stem[5:])) not in keep_meta:
            stale.add(f)
    if any(e not in kept for e in episodes):
        # a readable metadata file mixing kept and dropped episodes: rewrite it with the kept rows only
        for f in meta_files:
            if f in stale or f in broken:
                continue
            table = pq.read_table(f)
            mask = np.asarray(table.column("episode_index")) < len(kept)
            if not mask.all():
                shutil.copy2(f, _interrupted_path(root, f, suffix=".full"))
                pq.write_table(table.filter(pa.array(mask)), f)
    for f in sorted(stale):
        target = _interrupted_path(root, f)
        shutil.move(str(f), str(target))
    info.total_episodes = len(kept)
    info.total_frames = int(kept[-1]["dataset_to_index"]) if kept else 0
    info.splits = {"train": f"0:{len(kept)}"}
    write_info(info, root)
    per_episode = []
    for e in kept:
        stats = unflatten_dict({k[len("stats/") :]: v for k, v in e.items() if k.startswith("stats/")})
        per_episode.append({ft: {k: np.asarray(v) for k, v in st.items()} for ft, st in stats.items()})
    if per_episode:
        write_stats(aggregate_stats(per_episode), root)
    logger.warning(
        "%s: recording was interrupted; kept %d committed episodes, moved %d files to %s",
        root,
        len(kept),
        len(stale),
        root / "interrupted",
    )
    return len(kept)


def _interrupted_path(root: Path, f: Path, suffix: str = "") -> Path:
    target = root / "interrupted" / f.relative_to(root)
    target = target.with_name(target.name + suffix)
    target.parent.mkdir(parents=True, exist_ok=True)
    return target


def _sync_labels(path: Path, num_done: int) -> None:
    """Drop label lines of episodes the dataset does not hold (an interrupted run's last episode)."""
    if not path.exists():
        return
    lines = [ln for ln in path.read_text().splitlines() if ln.strip()]
    kept = [ln for ln in lines if json.loads(ln)["episode_index"] < num_done]
    path.write_text("".join(ln + "\n" for ln in kept))


class EpisodeAppender:
    """Appends worker-encoded episodes (`encode_episode`) to a LeRobotDataset opened for writing.

    It does what the data part of LeRobot's `save_episode` does (global index columns, task index,
    parquet file rotation by size, a new file when resuming) and hands the episode metadata and
    statistics to the dataset's `meta.save_episode`, so the files match LeRobot's writer.
    """

    def __init__(self, dataset):
        self.dataset = dataset
        self.meta = dataset.meta
        self._writer = None  # pyarrow.parquet.ParquetWriter of the current data file
        self._chunk_file: tuple[int, int] | None = None
        self._file_start_frame = 0

    def append(self, encoded: dict, task: str) -> None:
        import pyarrow as pa
        import pyarrow.parquet as pq
        from lerobot.datasets.compute_stats import compute_episode_stats
        from lerobot.datasets.io_utils import get_file_size_in_mb
        from lerobot.datasets.utils import update_chunk_file_indices

        meta, table, length = self.meta, encoded["table"], encoded["length"]
        episode_index, first_frame = meta.total_episodes, meta.total_frames
        meta.save_episode_tasks([task])
        position = {
            "index": np.arange(first_frame, first_frame + length),
            "episode_index": np.full((length,), episode_index),
            "task_index": np.full((length,), meta.get_task_index(task)),
        }
        for key, values in position.items():
            i = table.schema.get_field_index(key)
            table = table.set_column(i, table.schema.field(i), pa.array(values, table.schema.field(i).type))
        stats = encoded["stats"] | compute_episode_stats(position, meta.features)
        stats = {key: stats[key] for key in meta.features if key in stats}

        if self._chunk_file is None:
            chunk, file = 0, 0
            if meta.episodes is not None and len(meta.episodes) > 0:  # resuming: start a new file
                last = meta.episodes[-1]
                chunk, file = update_chunk_file_indices(
                    last["data/chunk_index"], last["data/file_index"], meta.chunks_size
                )
            self._chunk_file, self._file_start_frame = (chunk, file), first_frame
        elif self._writer is not None:  # (after a commit the next file is not open yet)
            path = self._data_path(*self._chunk_file)
            size_mb = get_file_size_in_mb(path)
            frames_in_file = first_frame - self._file_start_frame
            per_frame = size_mb / frames_in_file if frames_in_file > 0 else 0.0
            if size_mb + per_frame * length >= meta.data_files_size_in_mb:
                self.close()
                self._chunk_file = update_chunk_file_indices(*self._chunk_file, meta.chunks_size)
                self._file_start_frame = first_frame
        if self._writer is None:
            path = self._data_path(*self._chunk_file)
            path.parent.mkdir(parents=True, exist_ok=True)
            self._writer = pq.ParquetWriter(
                path, schema=table.schema, compression="snappy", use_dictionary=True
            )
        self._writer.write_table(table)
        chunk, file = self._chunk_file
        episode_metadata = {
            "data/chunk_index": chunk,
            "data/file_index": file,
            "dataset_from_index": first_frame,
            "dataset_to_index": first_frame + length,
        }
        meta.save_episode(episode_index, length, [task], stats, episode_metadata)

    def _data_path(self, chunk: int, file: int) -> Path:
        return Path(self.meta.root) / self.meta.data_path.format(chunk_index=chunk, file_index=file)

    def close(self) -> None:
        """Close the current data file (its parquet footer is written here)."""
        if self._writer is not None:
            self._writer.close()
            self._writer = None

    def commit(self) -> None:
        """Make every episode appended so far durable, so a killed run (SIGKILL, power loss) keeps them.

        A parquet file is readable only once its footer is written, and both the data file and LeRobot's
        episode-metadata file stay open between episodes; this closes both and moves each writer to a new
        file, which `recover_interrupted_dataset` relies on.
        """
        from lerobot.datasets.utils import update_chunk_file_indices

        meta = self.meta
        if self._writer is not None:
            self.close()
            self._chunk_file = update_chunk_file_indices(*self._chunk_file, meta.chunks_size)
            self._file_start_frame = meta.total_frames
        if getattr(meta, "_pq_writer", None) is not None or meta._metadata_buffer:
            meta._close_writer()
            latest = meta.latest_episode
            chunk, file = update_chunk_file_indices(
                latest["meta/episodes/chunk_index"][0],
                latest["meta/episodes/file_index"][0],
                meta.chunks_size,
            )
            latest["meta/episodes/chunk_index"], latest["meta/episodes/file_index"] = [chunk], [file]


def write_episode(dataset, episode: dict) -> None:
    """Video storage: frames through LeRobot's writer (images staged as PNG, then encoded to MP4)."""
    frames, task = episode["frames"], episode["labels"]["task"]
    for t in range(len(frames["action"])):
        dataset.add_frame({key: value[t] for key, value in frames.items()} | {"task": task})
    dataset.save_episode()


WORKER_PRELOAD = (  # imported once in the fork server, so each worker starts without importing them
    "lerobot_vital.envs.vital_sim_env",
    "lerobot_vital.envs.experts",
    "datasets",
    "lerobot.datasets.compute_stats",
    "lerobot.datasets.feature_utils",
    "lerobot.datasets.image_writer",
)


def _start_workers(cfg: RecordSimConfig):
    """Pool of `cfg.workers` simulation processes (None for 1: episodes then run in this process).

    Workers come from a fork server (POSIX) that imports `WORKER_PRELOAD` once: plain fork is unsafe
    once this process has run threaded native code (a pool forked from a process that had used
    torch and pyarrow deadlocked), and a spawned interpreter per worker would import everything again.
    """
    if cfg.workers == 1:
        return None
    if "forkserver" in mp.get_all_start_methods():
        context = mp.get_context("forkserver")
        context.set_forkserver_preload(list(WORKER_PRELOAD))
    else:
        context = mp.get_context("spawn")
    return context.Pool(cfg.workers, initializer=_worker_init, initargs=(cfg,))


def record(cfg: RecordSimConfig) -> Path:
    """Record the dataset described by `cfg`; returns its root."""
    pool = _start_workers(cfg)
    try:
        dataset, done = _open_dataset(cfg)
    except BaseException:
        if pool is not None:
            pool.terminate()
        raise
    appender = EpisodeAppender(dataset)
    labels_path = Path(cfg.root) / LABELS_FILE
    _sync_labels(labels_path, done)
    plans = [episode_plan(cfg, e) for e in range(done, cfg.num_episodes)]
    progress = tqdm(total=cfg.num_episodes, initial=done, desc=f"record {cfg.task}", unit="ep")

    def save(episode: dict) -> None:
        if "encoded" in episode:
            appender.append(episode["encoded"], episode["labels"]["task"])
        else:
            write_episode(dataset, episode)
        labels_path.parent.mkdir(parents=True, exist_ok=True)
        with labels_path.open("a") as f:
            f.write(json.dumps(episode["labels"]) + "\n")
        if (
            "encoded" in episode
            and cfg.commit_every > 0
            and dataset.meta.total_episodes % cfg.commit_every == 0
        ):
            appender.commit()
        progress.update(1)
        progress.set_postfix(success=episode["labels"]["is_success"], quality=episode["labels"]["quality"])

    try:
        if pool is None:
            _worker_init(cfg)
            for plan in plans:
                save(record_episode(plan))
        else:
            with pool:
                pending: deque = deque()
                for plan in plans:  # keep at most 2 episodes per worker in flight (bounded memory)
                    pending.append(pool.apply_async(record_episode, (plan,)))
                    if len(pending) >= 2 * cfg.workers:
                        save(pending.popleft().get())
                while pending:
                    save(pending.popleft().get())
    finally:
        progress.close()
        appender.close()
        dataset.finalize()
    if cfg.push_to_hub:
        dataset.push_to_hub()
    return Path(cfg.root)


def main(args: list[str] | None = None) -> None:
    logging.basicConfig(level=logging.INFO)
    cfg = draccus.parse(config_class=RecordSimConfig, args=args)
    root = record(cfg)
    logging.info("dataset written to %s", root)


if __name__ == "__main__":
    main()
