"""The rerun recording of steering (``--policy.rerun_path``), read back from the ``.rrd`` file."""

import numpy as np
import pytest
import torch
from test_vital_steered import _batch, _policy
from toys import FRONT, GEL, WRIST, read_rrd


def _run(policy, steps: int, seed: int = 0) -> list[torch.Tensor]:
    return [policy.select_action(_batch(seed=seed + s)) for s in range(steps)]


def test_the_recording_holds_every_steering_step_as_the_trace_does(tiny_policy_dir, tmp_path):
    path = tmp_path / "runs" / "steering.rrd"
    policy = _policy(tiny_policy_dir, num_candidates=3, rerun_path=str(path))
    actions = _run(policy, 16)  # two steering steps
    policy.reset()
    actions += _run(policy, 8, seed=100)  # a second episode, one step
    policy.recording.close()
    data = read_rrd(path)
    trace = policy.trace
    assert len(trace) == 3

    # timelines: frame runs over the whole run, episode and episode_step place each step in its episode
    chosen = data["/env0/chosen"]
    assert chosen["frame"] == [0, 8, 16]
    assert chosen["episode"] == [0, 0, 1]
    assert chosen["episode_step"] == [0, 8, 0]
    assert [c[0] for c in chosen["Scalars:scalars"]] == [float(r["chosen"]) for r in trace]
    scores = data["/env0/scores/visual"]["Scalars:scalars"]
    assert np.allclose(scores, [r["visual_scores"] for r in trace])
    edited = data["/env0/reward/edit"]["Scalars:scalars"]
    assert np.allclose([e[0] for e in edited], [r["edit_rewards"][-1] for r in trace])

    # the executed actions, one per env step, in raw units (what the base postprocessor hands the robot)
    logged = np.array(data["/env0/action"]["Scalars:scalars"])
    raw = policy.base_postprocessor(torch.cat(actions).float())
    assert data["/env0/action"]["frame"] == list(range(24))
    assert np.allclose(logged, raw.numpy(), atol=1e-5)

    # images: the real frames, the chosen candidate's decoded imagination and every candidate's front view
    for entity in (
        f"/env0/observation/{FRONT}",
        f"/env0/observation/{WRIST}",
        f"/env0/observation/{GEL}",
        f"/env0/imagined/chosen/{FRONT}",
        f"/env0/imagined/chosen/{GEL}",
        *(f"/env0/imagined/candidates/{i}" for i in range(3)),
    ):
        assert len(data[entity]["frame"]) == 3, entity

    # paths: the anchor is the chosen candidate's executed chunk; the edit moved the executed one off it
    last = policy.last_steering["result"]
    candidates = data["/env0/plan/candidates"]["LineStrips3D:strips"][-1]
    anchor = data["/env0/plan/anchor"]["LineStrips3D:strips"][-1][0]
    executed = data["/env0/plan/executed"]["LineStrips3D:strips"][-1][0]
    assert len(candidates) == 3
    assert np.allclose(anchor, candidates[last.chosen[0]])
    expected = policy.codec.unnormalize_action(last.actions)[0, :, :3].cumsum(0)
    assert np.allclose(np.array(executed)[1:], expected.numpy(), atol=1e-5)
    assert not np.allclose(anchor, executed)
    assert {"/timing_ms/total", "/timing_ms/sampling", "/env0/phase"} <= set(data)
    # and the viewer's layout travels with the recording
    from rerun.experimental import RrdReader

    assert len(RrdReader(str(path)).blueprints()) == 1


def test_base_mode_records_the_policys_own_frames_and_actions(tiny_policy_dir, tmp_path):
    path = tmp_path / "base.rrd"
    policy = _policy(tiny_policy_dir, mode="base", rerun_path=str(path))
    _run(policy, 8)
    policy.recording.close()
    data = read_rrd(path)
    assert len(data[f"/env0/observation/{FRONT}"]["frame"]) == 1
    assert len(data["/env0/action"]["frame"]) == 8
    assert not any(entity.startswith(("/env0/imagined", "/env0/scores")) for entity in data)


def test_with_execute_steps_the_recording_holds_the_actions_that_ran(tiny_policy_dir, tmp_path):
    path = tmp_path / "every4.rrd"
    policy = _policy(tiny_policy_dir, num_candidates=3, execute_steps=4, rerun_path=str(path))
    actions = _run(policy, 8)  # two steering steps of 4 executed actions each
    policy.recording.close()
    data = read_rrd(path)
    assert data["/env0/chosen"]["episode_step"] == [0, 4]
    assert data["/env0/action"]["frame"] == list(range(8))
    raw = policy.base_postprocessor(torch.cat(actions).float())
    assert np.allclose(np.array(data["/env0/action"]["Scalars:scalars"]), raw.numpy(), atol=1e-5)
    assert len(data["/env0/plan/executed"]["LineStrips3D:strips"][-1][0]) == 5  # start + 4 actions


def test_an_existing_recording_is_never_overwritten_nor_saved_with_the_policy(tiny_policy_dir, tmp_path):
    path = tmp_path / "steering.rrd"
    path.write_bytes(b"an earlier run")
    with pytest.raises(FileExistsError, match="policy.rerun_path"):
        _policy(tiny_policy_dir, mode="base", rerun_path=str(path))
    assert path.read_bytes() == b"an earlier run"

    policy = _policy(tiny_policy_dir, mode="base", rerun_path=str(tmp_path / "new.rrd"))
    policy.save_pretrained(tmp_path / "steered")
    from lerobot_vital import VitalSteeredPolicy

    assert VitalSteeredPolicy.from_pretrained(tmp_path / "steered").config.rerun_path is None


@pytest.mark.parametrize(
    "mode", ["visual_lookahead", "tactile_sampling", "tactile_guidance", "naive_fusion", "vital"]
)
def test_every_mode_records_its_own_stages(tiny_policy_dir, tmp_path, mode):
    path = tmp_path / f"{mode}.rrd"
    policy = _policy(tiny_policy_dir, mode=mode, num_candidates=3, rerun_path=str(path))
    _run(policy, 8)
    policy.recording.close()
    data = read_rrd(path)
    record = policy.trace[0]
    assert ("/env0/scores/visual" in data) == (record["visual_scores"] is not None)
    assert ("/env0/scores/tactile" in data) == (record["tactile_rewards"] is not None)
    assert ("/env0/imagined/candidates/2" in data) == (mode in ("visual_lookahead", "naive_fusion", "vital"))
    assert ("/env0/plan/candidates" in data) == (mode != "tactile_guidance")
    assert len(data["/env0/action"]["frame"]) == 8
