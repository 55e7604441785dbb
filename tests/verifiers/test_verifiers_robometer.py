import json

import pytest
import torch

from lerobot_vital.verifiers import RobometerVerifierConfig, RobometerVisualVerifier, load_visual_verifier

TEXT = "wipe the orange marks"


@pytest.fixture
def robometer(tiny_robometer) -> RobometerVisualVerifier:
    processor_dir, vlm_config = tiny_robometer
    torch.manual_seed(0)
    cfg = RobometerVerifierConfig(
        pretrained_path="tiny",
        base_model_id=processor_dir,
        context_frames=3,
        torch_dtype="float32",
        device="cpu",
        vlm_config=vlm_config,
        save_frozen=True,
    )
    return RobometerVisualVerifier(cfg)


def _spy(verifier: RobometerVisualVerifier) -> tuple[list[int], list[list]]:
    forwards = [0]
    verifier.reward_model.model.register_forward_hook(lambda *_: forwards.__setitem__(0, forwards[0] + 1))
    batches: list[list] = []
    encode = verifier.encoder.encode_samples
    verifier.encoder.encode_samples = lambda samples: (batches.append(samples), encode(samples))[1]
    return forwards, batches


def test_candidates_scored_in_one_batched_pass(robometer):
    forwards, batches = _spy(robometer)
    for _ in range(5):
        robometer.observe(torch.rand(3, 32, 32))
    frames = torch.rand(6, 3, 32, 32)
    scores = robometer.score(frames, TEXT)
    assert scores.shape == (6,) and ((scores >= 0) & (scores <= 1)).all()
    assert forwards[0] == 1 and len(batches) == 1
    samples = batches[0]
    assert len(samples) == 6
    assert all(seq.shape == (4, 32, 32, 3) and task == TEXT for seq, task in samples)  # 3 context + candidate
    assert all((seq[:3] == samples[0][0][:3]).all() for seq, _ in samples)  # shared context


def test_batched_scores_match_one_at_a_time(robometer):
    robometer.observe(torch.rand(3, 32, 32))
    frames = torch.rand(3, 3, 32, 32)
    batched = robometer.score(frames, TEXT)
    single = torch.cat([robometer.score(frames[i : i + 1], TEXT) for i in range(3)])
    torch.testing.assert_close(batched, single, atol=1e-4, rtol=1e-4)


def test_sliding_window_and_fresh_context_per_phase(robometer):
    observed = [torch.full((3, 8, 8), i / 10) for i in range(5)]
    for f in observed:
        robometer.observe(f)
    ctx = robometer.context()
    assert len(ctx) == 3 and all(torch.equal(a, b) for a, b in zip(ctx, observed[-3:], strict=True))
    robometer.score(torch.rand(1, 3, 32, 32), TEXT)
    assert len(robometer.context()) == 3
    robometer.score(torch.rand(1, 3, 32, 32), "wipe the black marks")  # new objective: context dropped
    assert robometer.context() == []
    robometer.observe(observed[0])
    robometer.reset()
    assert robometer.context() == []


def test_context_stride(tiny_robometer):
    processor_dir, vlm_config = tiny_robometer
    cfg = RobometerVerifierConfig(
        pretrained_path="tiny",
        base_model_id=processor_dir,
        context_frames=2,
        context_stride=3,
        torch_dtype="float32",
        device="cpu",
        vlm_config=vlm_config,
    )
    v = RobometerVisualVerifier(cfg)
    frames = [torch.full((3, 4, 4), float(i)) for i in range(10)]
    for f in frames:
        v.observe(f)
    assert [float(f[0, 0, 0]) for f in v.context()] == [6.0, 9.0]


def test_round_trip(robometer, tmp_path):
    frames = torch.rand(2, 3, 32, 32)
    before = robometer.score(frames, TEXT)
    robometer.save_pretrained(tmp_path)
    cfg = json.loads((tmp_path / "config.json").read_text())
    assert cfg["type"] == "robometer" and cfg["context_frames"] == 3
    loaded = load_visual_verifier(tmp_path)
    assert isinstance(loaded, RobometerVisualVerifier)
    torch.testing.assert_close(loaded.score(frames, TEXT), before)
