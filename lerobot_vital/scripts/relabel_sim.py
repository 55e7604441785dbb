"""Recompute the simulator's progress labels of a recorded dataset by replaying its episodes.

The simulated benchmark is deterministic given an episode's seed, goal and actions. So when a task's
progress definition changes, a dataset recorded with ``lerobot-vital-record-sim`` gets the new
``label.progress`` without being recorded again. This works for demonstrations, policy rollouts and their
merge alike. Each episode is reset with its seed and goal (from ``meta/vital_episode_labels.jsonl``) and
its recorded actions are executed. Every step's state and contact label must match the recorded ones, or
nothing is written. Then the progress column of the data files, the per-episode and global statistics and
each episode's ``final_progress`` are replaced. Each file is written beside its original and renamed over
it once every file is ready.

    lerobot-vital-relabel-sim --root=outputs/vital_sim/wipe/demos
"""

import json
import os
from dataclasses import dataclass
from pathlib import Path

import draccus
import numpy as np

from lerobot_vital.experiment.datasets import LABELS_FILE, read_labels
from lerobot_vital.scripts._cli import run_cli

PROGRESS, CONTACT, STATE, ACTION = "label.progress", "label.contact_state", "observation.state", "action"


@dataclass
class RelabelSimConfig:
    """Args:
    root: a LeRobotDataset recorded by ``lerobot-vital-record-sim`` (or merged from such datasets).
    task: the benchmark task; by default the one whose goals the episode labels name.
    state_tolerance: largest allowed difference between a replayed and a recorded state value.
    dry_run: replay and report how much the labels change, without writing anything.
    """

    root: str = ""
    task: str | None = None
    state_tolerance: float = 1e-4
    dry_run: bool = False

    def __post_init__(self) -> None:
        if not self.root:
            raise ValueError("root: give the dataset directory (--root=...)")
        if self.state_tolerance < 0:
            raise ValueError(f"state_tolerance must be >= 0, got {self.state_tolerance}")


def infer_task(labels: list[dict], task: str | None) -> str:
    from lerobot_vital.envs.tasks import GOALS

    goals = {row["goal"] for row in labels}
    matching = [t for t, g in GOALS.items() if goals <= set(g)]
    if task is not None:
        if task not in GOALS:
            raise ValueError(f"task={task!r}: expected one of {sorted(GOALS)}")
        if task not in matching:
            raise ValueError(f"task={task!r} has goals {GOALS[task]}, but the episodes name {sorted(goals)}")
        return task
    if len(matching) != 1:
        raise ValueError(f"cannot tell the task from the goals {sorted(goals)}: pass --task")
    return matching[0]


def replay_progress(
    env, label: dict, actions: np.ndarray, states: np.ndarray, contacts: np.ndarray, tol: float
) -> tuple[np.ndarray, float]:
    """Replay one episode -> (per-step progress before each action, progress after the last one)."""
    episode = label["episode_index"]
    obs, info = env.reset(seed=int(label["seed"]), options={"goal": label["goal"]})
    progress = np.empty(len(actions), np.float32)
    for t, action in enumerate(actions):
        diff = float(np.abs(obs["agent_pos"] - states[t]).max())
        if diff > tol or int(info["contact_state"]) != int(contacts[t]):
            raise ValueError(
                f"episode {episode} step {t}: the replay left the recording (state differs by {diff:.2e}, "
                f"contact state {int(info['contact_state'])} against {int(contacts[t])}): recorded with "
                "another version of the simulator, or not by lerobot-vital-record-sim"
            )
        progress[t] = info["progress"]
        obs, _, _, _, info = env.step(action)
    for key in ("visual_success", "contact_success"):
        if key in label and bool(label[key]) != bool(info[key]):
            raise ValueError(f"episode {episode}: replayed {key} {bool(info[key])}, recorded {label[key]}")
    return progress, float(info["progress"])


def _write_beside(path: Path, write) -> Path:
    """Write the new content of ``path`` to a hidden sibling (removed again if writing fails)."""
    tmp = path.with_name(f".relabel-{path.name}")
    try:
        write(tmp)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return tmp


def relabel(cfg: RelabelSimConfig) -> dict:
    """Replay every episode of ``cfg.root``; write the new labels unless ``dry_run``. Returns a summary."""
    import pyarrow as pa
    import pyarrow.parquet as pq
    from lerobot.datasets.compute_stats import aggregate_stats, get_feature_stats
    from lerobot.datasets.io_utils import load_info, load_stats
    from lerobot.datasets.utils import serialize_dict
    from lerobot.utils.io_utils import write_json

    from lerobot_vital.envs.vital_sim_env import VitalSimEnv

    root = Path(cfg.root)
    if not (root / "meta" / "info.json").is_file():
        raise FileNotFoundError(f"{root / 'meta' / 'info.json'} not found: not a LeRobotDataset")
    info = load_info(root)
    for key in (PROGRESS, CONTACT, STATE, ACTION):
        if key not in info.features:
            raise KeyError(f"{root}: feature {key!r} missing; it has {sorted(info.features)}")
    labels = {row["episode_index"]: row for row in read_labels(root)}
    missing = [k for k in ("seed", "goal") if any(k not in row for row in labels.values())]
    if missing:
        raise KeyError(f"{root / 'meta' / LABELS_FILE}: episode labels lack {missing}")
    task = infer_task(list(labels.values()), cfg.task)
    size = int(info.features["observation.images.front"]["shape"][0])

    data_files = sorted((root / "data").glob("chunk-*/file-*.parquet"))
    columns = ["index", "episode_index", "frame_index", ACTION, STATE, CONTACT, PROGRESS]
    by_episode: dict[int, dict[str, list]] = {}
    for table in (pq.read_table(f, columns=columns) for f in data_files):
        cols = {c: table.column(c).to_numpy(zero_copy_only=False) for c in columns}
        for ep in np.unique(cols["episode_index"]):
            rows = cols["episode_index"] == ep
            part = by_episode.setdefault(int(ep), {c: [] for c in columns})
            for c in columns:
                part[c].append(cols[c][rows])
    unknown = sorted(set(by_episode) - set(labels))
    if unknown:
        raise KeyError(f"{root}: episodes {unknown[:5]} have no row in meta/{LABELS_FILE}")

    longest = max(sum(len(a) for a in v[ACTION]) for v in by_episode.values())
    env = VitalSimEnv(task, "random", size, episode_length=longest + 1)
    new_progress: dict[int, float] = {}  # dataset index -> progress
    final: dict[int, float] = {}
    episode_stats: dict[int, dict] = {}
    change = []
    for ep in sorted(by_episode):
        part = {c: np.concatenate(v) for c, v in by_episode[ep].items()}
        order = np.argsort(part["frame_index"])
        part = {c: v[order] for c, v in part.items()}
        actions = np.stack(part[ACTION]).astype(np.float32)
        states = np.stack(part[STATE]).astype(np.float32)
        progress, final[ep] = replay_progress(
            env, labels[ep], actions, states, part[CONTACT], cfg.state_tolerance
        )
        change.append(float(np.abs(progress - part[PROGRESS].astype(np.float32)).max()))
        new_progress.update(zip(part["index"].tolist(), progress.tolist(), strict=True))
        episode_stats[ep] = get_feature_stats(progress[:, None], axis=0, keepdims=False)
    summary = {
        "root": str(root),
        "task": task,
        "episodes": len(by_episode),
        "frames": len(new_progress),
        "max_change": max(change) if change else 0.0,
        "episodes_changed": int(sum(c > 1e-6 for c in change)),
    }
    if cfg.dry_run:
        return summary

    ready: list[tuple[Path, Path]] = []
    try:
        for f in data_files:  # only the progress column changes; every other column is copied as it is
            table = pq.read_table(f)
            values = pa.array([new_progress[i] for i in table.column("index").to_pylist()], pa.float32())
            table = table.set_column(table.schema.get_field_index(PROGRESS), PROGRESS, values)
            ready.append((_write_beside(f, lambda p, t=table: pq.write_table(t, p)), f))
        for f in sorted((root / "meta" / "episodes").glob("chunk-*/file-*.parquet")):
            table = pq.read_table(f)
            eps = table.column("episode_index").to_pylist()
            for stat in episode_stats[eps[0]]:
                name = f"stats/{PROGRESS}/{stat}"
                if name in table.column_names:
                    field = table.schema.field(name)
                    values = pa.array([np.asarray(episode_stats[e][stat]).tolist() for e in eps], field.type)
                    table = table.set_column(table.schema.get_field_index(name), field, values)
            ready.append((_write_beside(f, lambda p, t=table: pq.write_table(t, p)), f))
        label_file = root / "meta" / LABELS_FILE
        rows = [
            {**labels[ep], "final_progress": final.get(ep, labels[ep].get("final_progress"))} for ep in labels
        ]
        text = "".join(json.dumps(r) + "\n" for r in sorted(rows, key=lambda r: r["episode_index"]))
        ready.append((_write_beside(label_file, lambda p: p.write_text(text)), label_file))
        stats = load_stats(root) or {}
        stats[PROGRESS] = aggregate_stats([{PROGRESS: st} for st in episode_stats.values()])[PROGRESS]
        stats_file = root / "meta" / "stats.json"
        ready.append((_write_beside(stats_file, lambda p: write_json(serialize_dict(stats), p)), stats_file))
    except BaseException:  # nothing is renamed yet: leave the dataset as it was
        for tmp, _ in ready:
            tmp.unlink(missing_ok=True)
        raise
    for tmp, target in ready:
        os.replace(tmp, target)
    return summary


@draccus.wrap()
def run(cfg: RelabelSimConfig) -> None:
    summary = relabel(cfg)
    verb = "would change" if cfg.dry_run else "changed"
    print(
        f"{summary['root']} ({summary['task']}): replayed {summary['episodes']} episodes, "
        f"{summary['frames']} frames; {verb} the progress of {summary['episodes_changed']} episodes "
        f"(largest change {summary['max_change']:.3f})"
    )


def main() -> None:
    run_cli(run, "lerobot-vital-relabel-sim")


if __name__ == "__main__":
    main()
