"""lerobot-vital-record-sim writes a LeRobotDataset v3 with labels, resumes, and lerobot-eval runs the env."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from lerobot_vital.scripts import record_sim
from lerobot_vital.scripts.record_sim import (
    CAMERAS,
    LABELS_FILE,
    EpisodeAppender,
    RecordSimConfig,
    dataset_features,
    encode_episode,
    episode_plan,
    full_features,
    main,
    write_episode,
)


def test_plan_is_deterministic_and_balanced():
    cfg = RecordSimConfig(task="pipette", num_episodes=40, seed=7, root="unused")
    plans = [episode_plan(cfg, e) for e in range(40)]
    assert plans == [episode_plan(cfg, e) for e in range(40)]
    assert sum(p["goal"] == "yellow" for p in plans) == 20
    assert {p["quality"] for p in plans} <= {"good", "too_light", "too_hard", "too_early"}
    with pytest.raises(ValueError, match="quality_mix key 'careless'"):
        RecordSimConfig(task="wipe", quality_mix={"careless": 1.0})
    with pytest.raises(ValueError, match="goal="):
        RecordSimConfig(task="wipe", goal="left")


def _random_frames(seed: int, length: int, size: int) -> dict:
    rng = np.random.default_rng(seed)
    frames = {
        f"observation.images.{c}": rng.integers(0, 256, (length, size, size, 3), np.uint8) for c in CAMERAS
    }
    frames["observation.state"] = rng.normal(size=(length, 8)).astype(np.float32)
    frames["action"] = rng.normal(size=(length, 7)).astype(np.float32)
    frames["label.contact_state"] = rng.integers(0, 9, (length, 1)).astype(np.int64)
    frames["label.progress"] = rng.uniform(size=(length, 1)).astype(np.float32)
    return frames


def _dataset_files(root: Path) -> dict[str, object]:
    """Parquet tables (schema metadata reduced to the features: LeRobot's writer adds a random
    fingerprint) and the bytes of every other file of a dataset."""
    import pyarrow.parquet as pq

    files = {}
    for path in sorted(p for p in root.rglob("*") if p.is_file()):
        rel = str(path.relative_to(root))
        if path.suffix == ".parquet":
            table = pq.read_table(path)
            hf = json.loads((table.schema.metadata or {}).get(b"huggingface", b"{}"))
            files[rel] = (table.replace_schema_metadata(None), hf.get("info"))
        else:
            files[rel] = path.read_bytes()
    return files


def test_worker_encoding_matches_lerobot_writer(tmp_path):
    """Episodes encoded in the workers and appended give the files of LeRobot's add_frame/save_episode."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    size = 24
    episodes = [(_random_frames(0, 12, size), "task a"), (_random_frames(1, 9, size), "task b")]
    episodes.append((_random_frames(2, 7, size), "task a"))

    def create(name):
        features = dataset_features(size, use_videos=False)
        return LeRobotDataset.create("local/x", 25, features, root=tmp_path / name, use_videos=False)

    reference = create("reference")
    for frames, task in episodes:
        write_episode(reference, {"frames": frames, "labels": {"task": task}})
    reference.finalize()
    fast = create("fast")
    appender = EpisodeAppender(fast)
    for frames, task in episodes:
        appender.append(encode_episode(frames, full_features(size, False), 25), task)
    appender.close()
    fast.finalize()

    expected, got = _dataset_files(tmp_path / "reference"), _dataset_files(tmp_path / "fast")
    assert list(got) == list(expected)
    for name, content in expected.items():
        if isinstance(content, tuple):
            assert got[name][0].equals(content[0]), name
            assert got[name][1] == content[1], name
        else:
            assert got[name] == content, name


def _small_run_args(root, *extra: str) -> list[str]:
    """A quick insertion recording: 32 px, one worker, 40-step episodes."""
    return [
        "--task=insertion",
        "--image_size=32",
        "--workers=1",
        f"--root={root}",
        "--repo_id=local/vital_test",
        "--episode_length=40",
        *extra,
    ]


def _data_rows(root):
    """Every data row of a dataset, in index order, without file-level metadata."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    tables = [pq.read_table(p) for p in sorted((root / "data").rglob("*.parquet"))]
    return pa.concat_tables(tables).replace_schema_metadata(None).sort_by("index")


def test_record_reload_and_resume(tmp_path, monkeypatch):
    """A run that fails mid-way keeps its finished episodes; resuming it gives the uninterrupted dataset."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    def args(root):
        return _small_run_args(root, "--quality_mix={good: 0.5, misaligned: 0.5}")

    root, fresh = tmp_path / "ds", tmp_path / "fresh"
    record_one = record_sim.record_episode

    def fail_on_episode_2(plan):
        if plan["episode_index"] == 2:
            raise RuntimeError("simulated crash")
        return record_one(plan)

    monkeypatch.setattr(record_sim, "record_episode", fail_on_episode_2)
    with pytest.raises(RuntimeError, match="simulated crash"):
        main([*args(root), "--num_episodes=3"])
    monkeypatch.setattr(record_sim, "record_episode", record_one)
    assert LeRobotDataset("local/vital_test", root=root).num_episodes == 2
    assert len((root / LABELS_FILE).read_text().splitlines()) == 2
    main([*args(root), "--num_episodes=3"])
    main([*args(fresh), "--num_episodes=3"])

    dataset = LeRobotDataset("local/vital_test", root=root)
    assert dataset.num_episodes == 3 and dataset.fps == 25
    for key, spec in dataset_features(32, use_videos=False).items():
        assert dataset.meta.features[key]["dtype"] == spec["dtype"]
    item = dataset[5]
    assert item["observation.images.gelsight"].shape == (3, 32, 32)
    assert item["observation.state"].shape == (8,) and item["action"].shape == (7,)
    assert item["task"].startswith("the robot inserts the purple peg into the top")
    assert item["label.contact_state"].dtype.is_floating_point is False
    assert 0.0 <= float(item["label.progress"]) <= 1.0

    assert _data_rows(root).equals(_data_rows(fresh))
    assert (root / "meta/stats.json").read_text() == (fresh / "meta/stats.json").read_text()
    assert (root / LABELS_FILE).read_text() == (fresh / LABELS_FILE).read_text()

    labels = [json.loads(line) for line in (root / LABELS_FILE).read_text().splitlines()]
    assert [row["episode_index"] for row in labels] == [0, 1, 2]
    lengths = dataset.meta.episodes["length"]
    for row, length in zip(labels, lengths, strict=True):
        assert row["source"] == "expert" and row["length"] == length
        assert row["goal"] in ("left", "right") and row["quality"] in ("good", "misaligned")
        assert isinstance(row["visual_success"], bool) and isinstance(row["contact_success"], bool)
    with pytest.raises(FileExistsError, match="resume"):
        main([*args(root), "--num_episodes=4", "--resume=false"])


@pytest.mark.slow
def test_lerobot_eval_runs_one_episode(tmp_path, tiny_policy_dir):
    """A random-weight diffusion policy (front + wrist, 32x32) driven by lerobot-eval on the plugin env."""
    out = tmp_path / "eval"
    env = dict(os.environ, MUJOCO_GL="egl", HF_HUB_OFFLINE="1")
    cmd = [
        str(Path(sys.executable).with_name("lerobot-eval")),
        f"--policy.path={tiny_policy_dir}",
        "--policy.device=cpu",
        "--env.type=vital_sim",
        "--env.task=wipe",
        "--env.goal=orange",
        "--env.image_size=32",
        "--env.episode_length=12",
        "--eval.n_episodes=1",
        "--eval.batch_size=1",
        f"--output_dir={out}",
    ]
    result = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr[-3000:]
    info = json.loads(next(out.rglob("eval_info.json")).read_text())
    assert info["overall"]["n_episodes"] == 1
    assert np.isfinite(info["overall"]["avg_sum_reward"])
    assert list(out.rglob("*.mp4")), "lerobot-eval rendered no video"


def test_record_policy_rollouts(tmp_path, tiny_policy_dir):
    """--policy_path records rollouts of a LeRobot policy (a random-weight diffusion policy at 32x32), here
    in 2 worker processes."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = tmp_path / "rollouts"
    args = [
        "--task=wipe",
        "--image_size=32",
        "--episode_length=16",
        "--workers=2",
        f"--policy_path={tiny_policy_dir}",
        f"--root={root}",
        "--repo_id=local/vital_rollouts",
    ]
    main([*args, "--num_episodes=2"])
    dataset = LeRobotDataset("local/vital_rollouts", root=root)
    assert dataset.num_episodes == 2 and dataset.num_frames == 32
    item = dataset[3]
    assert item["observation.images.front"].shape == (3, 32, 32) and item["action"].shape == (7,)
    assert item["task"] in ("wipe the orange marks", "wipe the black marks")
    labels = [json.loads(line) for line in (root / LABELS_FILE).read_text().splitlines()]
    assert [label["episode_index"] for label in labels] == [0, 1]
    assert [label["goal"] for label in labels] == ["orange", "black"]
    for label in labels:
        assert label["source"] == "policy" and label["quality"] == "policy"
        assert label["policy_path"] == str(tiny_policy_dir) and label["length"] == 16


def test_killed_recording_keeps_committed_episodes_and_resumes(tmp_path):
    """SIGKILL mid-run: resuming keeps the committed episodes, sets the rest aside, and completes the set."""
    import signal
    import time

    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    def args(root, n):
        return _small_run_args(root, "--commit_every=2", f"--num_episodes={n}")

    root, fresh = tmp_path / "ds", tmp_path / "fresh"
    proc = subprocess.Popen(
        [sys.executable, "-m", "lerobot_vital.scripts.record_sim", *args(root, 40)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env={**os.environ, "MUJOCO_GL": "egl"},
    )
    labels = root / LABELS_FILE
    deadline = time.time() + 300
    while time.time() < deadline and proc.poll() is None:
        if labels.is_file() and len(labels.read_text().splitlines()) >= 5:
            break
        time.sleep(0.05)
    assert proc.poll() is None, "the recording ended before it could be killed"
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    recorded = len(labels.read_text().splitlines())

    kept = record_sim.recover_interrupted_dataset(root)
    assert kept is not None and 4 <= kept <= recorded and kept % 2 == 0  # commits every 2 episodes
    assert (root / "interrupted").is_dir()
    assert LeRobotDataset("local/vital_test", root=root).num_episodes == kept
    assert record_sim.recover_interrupted_dataset(root) is None  # consistent now

    main(args(root, 7))
    main(args(fresh, 7))
    dataset = LeRobotDataset("local/vital_test", root=root)
    assert (
        dataset.num_episodes == 7
        and len(dataset) == LeRobotDataset("local/vital_test", root=fresh).num_frames
    )
    assert _data_rows(root).equals(_data_rows(fresh))
    assert (root / LABELS_FILE).read_text() == (fresh / LABELS_FILE).read_text()
    got, want = (json.loads((r / "meta/stats.json").read_text()) for r in (root, fresh))
    for key in want:
        for stat in want[key]:
            np.testing.assert_allclose(np.asarray(got[key][stat]), np.asarray(want[key][stat]), rtol=1e-5)


def test_merged_datasets_reload_with_every_episode_and_relabelled(tmp_path):
    """Demonstrations + rollouts merged into one world-model dataset (the pipeline's ``wm_data`` stage)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from lerobot_vital.experiment.datasets import merge_datasets

    a, b, merged = tmp_path / "a", tmp_path / "b", tmp_path / "merged"
    main([*_small_run_args(a), "--num_episodes=2"])
    main([*_small_run_args(b), "--num_episodes=1", "--seed=7"])
    merge_datasets([a, b], merged, "local/merged")
    dataset = LeRobotDataset("local/merged", root=merged)
    sources = [LeRobotDataset("local/vital_test", root=r) for r in (a, b)]
    assert dataset.num_episodes == 3 and dataset.num_frames == sum(s.num_frames for s in sources)
    last = dataset[dataset.num_frames - 1]  # the second source's last frame, images decoded
    torch.testing.assert_close(
        last["observation.images.front"], sources[1][sources[1].num_frames - 1]["observation.images.front"]
    )
    labels = [json.loads(line) for line in (merged / LABELS_FILE).read_text().splitlines()]
    assert [r["episode_index"] for r in labels] == [0, 1, 2]
    assert [r["source_dataset"] for r in labels] == [str(a), str(a), str(b)]
    assert not (tmp_path / "merged.tmp").exists()
