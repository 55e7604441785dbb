"""The wiping bundle shipped in ``checkpoints/vital_sim/wipe`` loads and steers with the current code."""

import json
from pathlib import Path

import numpy as np

BUNDLE = Path(__file__).resolve().parents[2] / "checkpoints" / "vital_sim" / "wipe"


def _strings(value):
    if isinstance(value, str):
        yield value
    elif isinstance(value, dict):
        for item in value.values():
            yield from _strings(item)
    elif isinstance(value, list):
        for item in value:
            yield from _strings(item)


def test_shipped_bundle_records_no_machine_paths():
    configs = sorted(BUNDLE.rglob("config.json"))
    assert len(configs) >= 5  # the bundle, base policy, world model and both verifiers
    for config in configs:
        for text in _strings(json.loads(config.read_text())):
            assert not text.startswith(("/", "~")), f"{config.relative_to(BUNDLE)} records {text}"


def test_shipped_bundle_steers_one_chunk_with_its_own_head():
    from lerobot_vital.envs.vital_sim_env import VitalSimEnv
    from lerobot_vital.experiment.diagnostics import load_steered, policy_image_size, run_steered_episode

    policy, pre, post = load_steered(str(BUNDLE), "vital")
    head = policy.steerer.visual_verifier
    # the latent head was trained on this very world model (its float16 copy)
    assert head.config.world_model_fingerprint == policy.world_model.fingerprint()
    assert head.config.lookahead_noise == policy.steerer.lookahead_noise
    env = VitalSimEnv("wipe", "orange", policy_image_size(policy), episode_length=8)
    steps = []
    actions, info = run_steered_episode(
        env, policy, pre, post, 0, "orange", lambda p, last, _: steps.append(last)
    )
    assert len(actions) == 8 and len(steps) == 1
    result = steps[0]["result"]
    assert result.candidates.shape[0] == policy.config.num_candidates
    assert np.isfinite(np.stack(actions)).all()
    assert 0.0 <= info["progress"] <= 1.0
