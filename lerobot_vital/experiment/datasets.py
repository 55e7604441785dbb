"""Merging recorded LeRobotDatasets (demonstrations + policy rollouts) with their episode labels."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

LABELS_FILE = "vital_episode_labels.jsonl"


def read_labels(root: Path) -> list[dict]:
    path = Path(root) / "meta" / LABELS_FILE
    if not path.is_file():
        raise FileNotFoundError(f"{path} not found: record the dataset with lerobot-vital-record-sim")
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def merge_datasets(sources: list[Path], target: Path, repo_id: str) -> None:
    """Aggregate ``sources`` into ``target`` (episodes in source order) and re-index their labels.

    Written into a temporary sibling first and renamed at the end, so an interrupted merge leaves no
    half-written dataset behind.
    """
    from lerobot.datasets.aggregate import aggregate_datasets

    tmp = target.with_name(target.name + ".tmp")
    if tmp.exists():
        shutil.rmtree(tmp)
    labels, offset = [], 0
    for src in sources:
        info = json.loads((Path(src) / "meta" / "info.json").read_text())
        rows = sorted(read_labels(src), key=lambda r: r["episode_index"])
        if len(rows) != info["total_episodes"]:
            raise ValueError(f"{src}: {len(rows)} label rows for {info['total_episodes']} episodes")
        for row in rows:
            labels.append({**row, "episode_index": row["episode_index"] + offset, "source_dataset": str(src)})
        offset += info["total_episodes"]
    aggregate_datasets(
        repo_ids=[f"local/{Path(s).name}" for s in sources],
        aggr_repo_id=repo_id,
        roots=[Path(s) for s in sources],
        aggr_root=tmp,
        # one output file per source file: appending rewrites (and re-embeds the images of) the whole
        # growing file each time, quadratic in the dataset size
        concatenate_data=False,
    )
    (tmp / "meta" / LABELS_FILE).write_text("".join(json.dumps(r) + "\n" for r in labels))
    if target.exists():
        shutil.rmtree(target)
    tmp.rename(target)
