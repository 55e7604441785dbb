import json

import pytest
import torch
from lerobot.rewards import get_reward_model_class, make_reward_model_config, make_reward_pre_post_processors
from safetensors.torch import load_file

from lerobot_vital.verifiers import (
    ClipVisualConfig,
    ClipVisualVerifier,
    VitalProgressConfig,
    VitalProgressRewardModel,
    load_visual_verifier,
)
from lerobot_vital.verifiers.progress.modeling_progress import augment_frames
from lerobot_vital.verifiers.training import ProgressSamples, train_progress_model

ORANGE, BLACK = "wipe the orange marks", "wipe the black marks"


def _progress_model(text_dir: str, **kw) -> VitalProgressRewardModel:
    torch.manual_seed(0)
    cfg = VitalProgressConfig(
        device="cpu",
        image_size=16,
        channels=(8, 16),
        hidden_dim=32,
        text_encoder_path=text_dir,
        text_dim=32,
        dropout=0.0,
        **kw,
    )
    return VitalProgressRewardModel(cfg)


def _count_forward(module: torch.nn.Module) -> list[int]:
    calls = [0]
    module.register_forward_hook(lambda *_: calls.__setitem__(0, calls[0] + 1))
    return calls


def test_progress_registered_as_lerobot_reward_type(tiny_text_encoder_dir):
    cfg = make_reward_model_config(
        "vital_progress", device="cpu", text_encoder_path=tiny_text_encoder_dir, text_dim=32
    )
    assert isinstance(cfg, VitalProgressConfig) and cfg.type == "vital_progress"
    assert get_reward_model_class("vital_progress") is VitalProgressRewardModel
    pre, _ = make_reward_pre_post_processors(cfg)
    assert pre is not None


def test_progress_scores_candidates_in_one_pass(tiny_text_encoder_dir):
    model = _progress_model(tiny_text_encoder_dir).eval()
    calls = _count_forward(model.net)
    frames = torch.rand(7, 3, 24, 24)
    scores = model.score(frames, ORANGE)
    assert calls[0] == 1
    assert scores.shape == (7,)
    assert ((scores >= 0) & (scores <= 1)).all()
    reward = model.compute_reward({"observation.images.front": frames, "task": [ORANGE] * 7})
    torch.testing.assert_close(reward, scores)


def test_progress_forward_uses_rival_goal_negatives(tiny_text_encoder_dir):
    model = _progress_model(tiny_text_encoder_dir).train()
    batch = {
        "observation.images.front": torch.rand(4, 3, 16, 16),
        "task": [ORANGE] * 4,
        "label.progress": torch.ones(4, 1),
    }
    seen: list[list[str]] = []
    embed = model.embed_texts
    model.embed_texts = lambda texts: (seen.append(list(texts)), embed(texts))[1]
    loss, info = model.forward(batch)
    assert torch.isfinite(loss) and loss.requires_grad
    assert seen[0] == [ORANGE] * 4 + [BLACK] * 4


def test_progress_learns_goal_direction_and_progress(tiny_text_encoder_dir):
    """Right-side frames progress toward the orange goal; left-side toward the black one."""
    model = _progress_model(tiny_text_encoder_dir, augment=False)
    g = torch.Generator().manual_seed(0)
    n = 64
    frac = torch.rand(n, generator=g)
    frames = torch.full((2 * n, 3, 16, 16), 0.9)
    for i in range(n):
        w = 1 + int(frac[i] * 6)
        frames[i, :, 4:12, 16 - w :] = torch.tensor([1.0, 0.5, 0.0]).view(3, 1, 1)  # orange, right
        frames[n + i, :, 4:12, :w] = 0.05  # black, left
    texts = [ORANGE, BLACK]
    idx = torch.arange(2 * n)
    samples = ProgressSamples(
        frames=(frames * 255).to(torch.uint8),
        frame_index=torch.cat([idx, idx]),
        text_index=torch.cat([torch.zeros(n), torch.ones(n), torch.ones(n), torch.zeros(n)]).long(),
        targets=torch.cat([frac, frac, torch.zeros(n), torch.zeros(n)]),
        texts=texts,
    )
    train_progress_model(model, samples, steps=250, batch_size=32, learning_rate=3e-3, show_progress=False)
    right = frames[:n][frac > 0.7]
    right_low = frames[:n][frac < 0.2]
    assert model.score(right, ORANGE).mean() > model.score(right, BLACK).mean() + 0.3
    assert model.score(right, ORANGE).mean() > model.score(right_low, ORANGE).mean() + 0.3


def test_progress_save_load_round_trip(tiny_text_encoder_dir, tmp_path):
    model = _progress_model(tiny_text_encoder_dir).eval()
    frames = torch.rand(3, 3, 16, 16)
    model.save_pretrained(tmp_path)
    config = json.loads((tmp_path / "config.json").read_text())
    assert config["type"] == "vital_progress"
    assert not any(k.startswith("text_encoder.") for k in load_file(tmp_path / "model.safetensors"))
    loaded = load_visual_verifier(tmp_path)
    assert isinstance(loaded, VitalProgressRewardModel)
    torch.testing.assert_close(loaded.score(frames, ORANGE), model.score(frames, ORANGE))


def test_augmentations_keep_range_and_change_frames():
    cfg = VitalProgressConfig(device="cpu", text_dim=32)
    frames = torch.rand(4, 3, 16, 16)
    out = augment_frames(frames, cfg, torch.Generator().manual_seed(0))
    assert out.shape == frames.shape
    assert out.min() >= 0 and out.max() <= 1
    assert not torch.allclose(out, frames)


def _clip(tiny_clip_dir: str, **kw) -> ClipVisualVerifier:
    torch.manual_seed(0)
    cfg = ClipVisualConfig(
        model_name="TinyCLIP-test", pretrained=None, model_config_dir=tiny_clip_dir, save_frozen=True, **kw
    )
    return ClipVisualVerifier(cfg).eval()


def test_clip_scores_batched_in_unit_interval(tiny_clip_dir):
    v = _clip(tiny_clip_dir)
    calls = _count_forward(v.clip.visual)
    frames = torch.rand(6, 3, 20, 20)
    orange = v.score(frames, ORANGE)
    black = v.score(frames, BLACK)
    assert calls[0] == 2 and orange.shape == (6,)
    torch.testing.assert_close(orange + black, torch.ones(6))  # softmax against the rival goal
    single = v.score(frames, "put the dropper back to the red cup")  # no rival: calibrated sigmoid
    assert ((single > 0) & (single < 1)).all()


def test_clip_round_trip_and_spec(tiny_clip_dir, tmp_path):
    v = _clip(tiny_clip_dir)
    frames = torch.rand(2, 3, 20, 20)
    v.save_pretrained(tmp_path)
    assert json.loads((tmp_path / "config.json").read_text())["type"] == "clip"
    torch.testing.assert_close(load_visual_verifier(tmp_path).score(frames, ORANGE), v.score(frames, ORANGE))
    spec = load_visual_verifier("clip:TinyCLIP-test", model_config_dir=tiny_clip_dir)
    assert isinstance(spec, ClipVisualVerifier) and spec.config.pretrained is None


def test_unknown_saved_type_names_the_file(tmp_path):
    (tmp_path / "config.json").write_text(json.dumps({"type": "tactile_alignment"}))
    with pytest.raises(ValueError, match="config.json"):
        load_visual_verifier(tmp_path)


def _candidate_sets(g: torch.Generator, sets: int, n: int = 5):
    """Sibling frames whose real progress is the width of an orange bar (what a steering step ranks)."""
    import numpy as np

    from lerobot_vital.verifiers.candidates import CandidateSets

    width = torch.randint(1, 12, (sets, n), generator=g)
    frames = torch.full((sets, n, 3, 16, 16), 0.9)
    for s in range(sets):
        for i in range(n):
            frames[s, i, :, 6:10, : int(width[s, i])] = torch.tensor([1.0, 0.5, 0.0]).view(3, 1, 1)
    return CandidateSets(
        {"observation.images.front": (frames * 255).to(torch.uint8).numpy()},
        (width.float() / 12).numpy(),
        [ORANGE] * sets,
        np.arange(sets),
        np.zeros(sets, dtype=np.int64),
    )


def test_ranking_loss_teaches_the_order_of_sibling_candidates(tiny_text_encoder_dir, tmp_path):
    """Per-frame targets carry nothing here (all 0.5); the candidate sets' ranking loss alone must teach the
    model to order siblings by their real progress."""
    from lerobot_vital.experiment.diagnostics import candidate_ranking
    from lerobot_vital.verifiers.candidates import CandidateSets, rank_candidates, score_candidates

    g = torch.Generator().manual_seed(0)
    train, held_out = _candidate_sets(g, 64), _candidate_sets(g, 16)
    train = CandidateSets.load(train.save(tmp_path / "train.npz"))
    frames = torch.from_numpy(train.frames["observation.images.front"].reshape(-1, 3, 16, 16))
    samples = ProgressSamples(
        frames=frames,
        frame_index=torch.arange(len(frames)),
        text_index=torch.zeros(len(frames), dtype=torch.long),
        targets=torch.full((len(frames),), 0.5),
        texts=[ORANGE],
    )
    model = _progress_model(tiny_text_encoder_dir, augment=False)
    before = candidate_ranking(
        rank_candidates(
            score_candidates(held_out, model.score, "observation.images.front"), held_out.progress
        )
    )
    losses = train_progress_model(
        model, samples, steps=150, batch_size=16, learning_rate=3e-3, show_progress=False, candidates=train
    )
    assert losses[-1] < losses[0]
    after = candidate_ranking(
        rank_candidates(
            score_candidates(held_out, model.score, "observation.images.front"), held_out.progress
        )
    )
    assert after["rho_score_progress"] > 0.8 > before["rho_score_progress"] + 0.3
    assert after["verifier_pick_gap"] < after["random_pick_gap"]

    # the model's camera must be in the sets, and a pairless batch has zero loss
    wrist = _progress_model(tiny_text_encoder_dir, image_key="observation.images.wrist")
    with pytest.raises(KeyError, match="observation.images.wrist"):
        train_progress_model(wrist, samples, steps=1, show_progress=False, candidates=train)
    flat = torch.full((1, 3), 0.5)
    loss, info = model.ranking_loss_on_sets(torch.rand(1, 3, 3, 16, 16), [ORANGE], flat)
    assert loss.item() == 0.0 and info["pair_accuracy"] != info["pair_accuracy"]


def test_candidate_set_files_are_checked(tmp_path):
    import numpy as np

    from lerobot_vital.verifiers.candidates import CandidateSets

    g = torch.Generator().manual_seed(1)
    sets = _candidate_sets(g, 3)
    with pytest.raises(FileNotFoundError, match="missing.npz"):
        CandidateSets.load(tmp_path / "missing.npz")
    np.savez(tmp_path / "other.npz", progress=np.zeros((3, 5)))
    with pytest.raises(KeyError, match="other.npz"):
        CandidateSets.load(tmp_path / "other.npz")
    with pytest.raises(ValueError, match="texts"):
        CandidateSets(sets.frames, sets.progress, [ORANGE], sets.seeds, sets.steps)
    both = CandidateSets.load([sets.save(tmp_path / "a.npz"), sets.save(tmp_path / "b.npz")])
    assert len(both) == 6 and both.texts == sets.texts * 2
    with pytest.raises(KeyError, match="observation.images.wrist"):
        both.camera_frames("observation.images.wrist")


def test_imagination_fidelity_compares_imagined_siblings_with_real_ones():
    import numpy as np

    from lerobot_vital.experiment.diagnostics import imagination_fidelity
    from lerobot_vital.verifiers.candidates import CandidateSets

    sets = _candidate_sets(torch.Generator().manual_seed(2), 4)
    cam = "observation.images.front"
    real = sets.frames[cam]
    perfect = CandidateSets(
        sets.frames, sets.progress, sets.texts, sets.seeds, sets.steps, {cam: real.copy()}
    )
    f = imagination_fidelity(perfect, cam)
    assert f["imagined_error"] == 0 and f["distance_corr"] == pytest.approx(1.0)
    assert f["real_sibling_distance"] == f["imagined_sibling_distance"] > 0
    # an imagination that draws every sibling alike tells them apart by nothing
    alike = np.repeat(real[:, :1], real.shape[1], axis=1)
    blind = CandidateSets(sets.frames, sets.progress, sets.texts, sets.seeds, sets.steps, {cam: alike})
    f = imagination_fidelity(blind, cam)
    assert f["imagined_sibling_distance"] == 0 and f["imagined_error"] > 0 and np.isnan(f["distance_corr"])
    with pytest.raises(KeyError, match="imagined"):
        imagination_fidelity(sets, cam)
