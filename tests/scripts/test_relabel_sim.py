"""Relabelling a recorded benchmark dataset by replaying its episodes."""

import json

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from lerobot_vital.scripts.record_sim import main as record
from lerobot_vital.scripts.relabel_sim import RelabelSimConfig, relabel


def _record(root, task="wipe", episodes=2, length=40):
    record(
        [
            f"--task={task}",
            "--image_size=32",
            "--workers=1",
            f"--root={root}",
            "--repo_id=local/vital_test",
            f"--episode_length={length}",
            f"--num_episodes={episodes}",
        ]
    )


def _column(root, name):
    tables = [pq.read_table(p) for p in sorted((root / "data").rglob("*.parquet"))]
    table = pa.concat_tables(tables).sort_by("index")
    return np.asarray(table.column(name).to_pylist(), dtype=np.float64)


def _rewrite_column(root, name, fn):
    for path in sorted((root / "data").rglob("*.parquet")):
        table = pq.read_table(path)
        i = table.schema.get_field_index(name)
        new = np.asarray(fn(np.asarray(table.column(name).to_pylist())))
        values = pa.array(new.tolist(), table.schema.field(name).type)
        pq.write_table(table.set_column(i, table.schema.field(name), values), path)


def test_relabel_restores_the_simulators_progress_and_its_statistics(tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = tmp_path / "demos"
    _record(root)
    recorded = _column(root, "label.progress")
    labels = (root / "meta" / "vital_episode_labels.jsonl").read_text()
    assert recorded.max() > 0.05  # the grasp alone moves the staged wiping progress
    _rewrite_column(root, "label.progress", lambda v: np.zeros_like(v, dtype=np.float32))

    summary = relabel(RelabelSimConfig(root=str(root), dry_run=True))
    assert summary["task"] == "wipe" and summary["episodes_changed"] == 2
    np.testing.assert_array_equal(_column(root, "label.progress"), 0.0)  # a dry run writes nothing

    summary = relabel(RelabelSimConfig(root=str(root)))
    np.testing.assert_allclose(_column(root, "label.progress"), recorded, atol=1e-6)
    assert (root / "meta" / "vital_episode_labels.jsonl").read_text() == labels
    assert not list(root.rglob(".relabel-*"))
    dataset = LeRobotDataset("local/vital_test", root=root)
    assert dataset.meta.stats["label.progress"]["max"][0] == pytest.approx(recorded.max(), abs=1e-6)
    assert relabel(RelabelSimConfig(root=str(root)))["episodes_changed"] == 0


def test_relabel_refuses_a_replay_that_leaves_the_recording_and_writes_nothing(tmp_path):
    root = tmp_path / "demos"
    _record(root, episodes=1)
    _rewrite_column(root, "label.progress", lambda v: np.full_like(v, 0.5, dtype=np.float32))
    _rewrite_column(root, "action", lambda v: np.asarray(v) * -1.0)  # not the actions that made the states
    with pytest.raises(ValueError, match="episode 0 step .*left the recording"):
        relabel(RelabelSimConfig(root=str(root)))
    np.testing.assert_array_equal(_column(root, "label.progress"), 0.5)
    with pytest.raises(ValueError, match="task='insertion' has goals"):
        relabel(RelabelSimConfig(root=str(root), task="insertion"))
    labels = root / "meta" / "vital_episode_labels.jsonl"
    rows = [json.loads(line) for line in labels.read_text().splitlines()]
    labels.write_text("".join(json.dumps({k: v for k, v in r.items() if k != "seed"}) + "\n" for r in rows))
    with pytest.raises(KeyError, match="lack \\['seed'\\]"):
        relabel(RelabelSimConfig(root=str(root)))


def test_relabel_interrupted_while_writing_leaves_the_dataset_as_it_was(tmp_path, monkeypatch):
    root = tmp_path / "demos"
    _record(root, episodes=1)
    _rewrite_column(root, "label.progress", lambda v: np.full_like(v, 0.5, dtype=np.float32))
    before = {p: p.read_bytes() for p in root.rglob("*") if p.is_file()}
    calls = []

    def write_then_fail(table, path, *args, **kwargs):
        calls.append(path)
        if len(calls) == 2:  # the data file is written, the episode metadata fails half-way
            open(path, "wb").write(b"partial")
            raise OSError("disk full")
        return real_write(table, path, *args, **kwargs)

    real_write = pq.write_table
    monkeypatch.setattr(pq, "write_table", write_then_fail)
    with pytest.raises(OSError, match="disk full"):
        relabel(RelabelSimConfig(root=str(root)))
    assert {p: p.read_bytes() for p in root.rglob("*") if p.is_file()} == before
