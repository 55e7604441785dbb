"""lerobot-vital-record-sim writes a LeRobotDataset v3 with labels, resumes, and lerobot-eval runs the env."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from lerobot_vital.scripts.record_sim import (
    LABELS_FILE,
    RecordSimConfig,
    dataset_features,
    episode_plan,
    main,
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


def test_record_reload_and_resume(tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = tmp_path / "ds"
    args = [
        "--task=insertion",
        "--image_size=32",
        "--workers=1",
        f"--root={root}",
        "--repo_id=local/vital_test",
    ]
    main([*args, "--num_episodes=2", "--quality_mix={good: 0.5, misaligned: 0.5}", "--episode_length=40"])
    main([*args, "--num_episodes=3", "--quality_mix={good: 0.5, misaligned: 0.5}", "--episode_length=40"])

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

    labels = [json.loads(line) for line in (root / LABELS_FILE).read_text().splitlines()]
    assert [row["episode_index"] for row in labels] == [0, 1, 2]
    lengths = dataset.meta.episodes["length"]
    for row, length in zip(labels, lengths, strict=True):
        assert row["source"] == "expert" and row["length"] == length
        assert row["goal"] in ("left", "right") and row["quality"] in ("good", "misaligned")
        assert isinstance(row["visual_success"], bool) and isinstance(row["contact_success"], bool)
    with pytest.raises(FileExistsError, match="resume"):
        main([*args, "--num_episodes=4", "--resume=false"])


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
