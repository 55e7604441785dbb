"""examples/steer_on_robot.py: the Python control loop the README shows for a robot runs on the shipped
bundle and names what a robot's observation lacks."""

from pathlib import Path

import numpy as np
import pytest
from toys import load_script, read_rrd

ROOT = Path(__file__).resolve().parents[2]


def _example():
    return load_script("examples/steer_on_robot.py")


def test_robot_loop_steers_a_chunk_every_eight_steps(capsys, tmp_path):
    example = _example()
    bundle = str(ROOT / "checkpoints" / "vital_sim" / "wipe")
    recording = tmp_path / "steering.rrd"
    summary = example.main([f"--policy_path={bundle}", "--steps=9", "--seed=3", f"--rerun_path={recording}"])
    assert summary["steps"] == 9
    assert summary["steering_steps"] == 2  # steps 0 and 8: a new chunk when the 8 queued actions are used
    printed = capsys.readouterr().out
    assert '"tactile_text": "wipe the board"' in printed
    assert 0.0 <= summary["info"]["progress"] <= 1.0
    # the rerun recording holds both steering steps, with the ten candidates' imagined front views
    data = read_rrd(recording)
    assert data["/env0/chosen"]["frame"] == [0, 8]
    assert len(data["/env0/scores/visual"]["Scalars:scalars"][0]) == 10
    assert len(data["/env0/imagined/candidates/9"]["frame"]) == 2


def test_robot_observation_errors_name_the_camera_and_the_missing_key():
    example = _example()
    frames = {"front": np.zeros((8, 8, 3), np.uint8), "wrist": np.zeros((8, 8), np.uint8)}
    with pytest.raises(ValueError, match="camera 'wrist'"):
        example.to_batch(frames, np.zeros(8), "wipe the orange marks")
    policy, _, _ = example.load(str(ROOT / "checkpoints" / "vital_sim" / "wipe"), "vital", "cpu")
    batch = example.to_batch({"front": frames["front"]}, np.zeros(8), "wipe the orange marks")
    with pytest.raises(KeyError, match="observation.images.gelsight"):
        example.check_inputs(policy, batch)


def test_robot_loop_refuses_a_directory_without_a_policy(tmp_path):
    with pytest.raises(FileNotFoundError, match="no config.json"):
        _example().load(str(tmp_path), "vital", "cpu")
