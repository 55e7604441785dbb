import json

import pytest
import torch
from safetensors.torch import load_file

from lerobot_vital.verifiers import (
    AnyTouch2ClipConfig,
    AnyTouch2ClipVerifier,
    TactileAlignmentConfig,
    TactileAlignmentVerifier,
    load_tactile_verifier,
)
from lerobot_vital.verifiers.contact_states import CONTACT_STATE_NAMES, PHRASE_RELEVANCE, contact_state_names
from lerobot_vital.verifiers.training import build_text_table, train_tactile_alignment


def _verifier(text_dir: str, **kw) -> TactileAlignmentVerifier:
    torch.manual_seed(0)
    cfg = TactileAlignmentConfig(
        latent_dim=12, hidden_dim=32, text_encoder_path=text_dir, text_dim=32, dropout=0.0, **kw
    )
    return TactileAlignmentVerifier(cfg)


def _synthetic_latents(n_per_state: int, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    """Each contact state a distinct token pattern (P=6, D=12) plus noise."""
    g = torch.Generator().manual_seed(seed)
    protos = torch.randn(len(CONTACT_STATE_NAMES), 6, 12, generator=g)
    states = torch.arange(len(CONTACT_STATE_NAMES)).repeat_interleave(n_per_state)
    latents = protos[states] + 0.3 * torch.randn(len(states), 6, 12, generator=g)
    return latents, states


def test_contact_state_names_follow_env_enum():
    assert contact_state_names() == CONTACT_STATE_NAMES
    assert len(set(CONTACT_STATE_NAMES)) == len(CONTACT_STATE_NAMES)


def test_reward_gradient_finite_and_nonzero(tiny_text_encoder_dir):
    v = _verifier(tiny_text_encoder_dir)
    latent = torch.randn(4, 6, 12, requires_grad=True)
    reward = v.reward(latent, "wipe the board")
    assert reward.shape == (4,)
    assert ((reward >= -1) & (reward <= 1)).all()
    reward.sum().backward()
    assert torch.isfinite(latent.grad).all()
    assert latent.grad.abs().sum() > 0


def test_text_embeddings_cached_once_per_phrase(tiny_text_encoder_dir):
    v = _verifier(tiny_text_encoder_dir)
    calls: list[list[str]] = []
    forward = v.text_encoder.forward
    v.text_encoder.forward = lambda texts: (calls.append(list(texts)), forward(texts))[1]
    latent = torch.randn(2, 6, 12)
    for _ in range(3):
        v.reward(latent, "grasp lightly")
        v.reward(latent, "grasp heavily")
    v.embed_texts(["grasp lightly", "insert the peg", "insert the peg"])
    assert calls == [["grasp lightly"], ["grasp heavily"], ["insert the peg"]]


def test_text_table_positives_and_relevance():
    table = build_text_table(CONTACT_STATE_NAMES)
    firm = CONTACT_STATE_NAMES.index("firm")
    wipe = table.texts.index("wipe the board")
    assert table.positive[firm, wipe]
    assert not table.positive[CONTACT_STATE_NAMES.index("light"), wipe]
    q = table.phrases.index("grasp heavily")
    assert (
        table.relevance[q, CONTACT_STATE_NAMES.index("squeezing")]
        > table.relevance[q, CONTACT_STATE_NAMES.index("holding")]
    )
    assert torch.isnan(
        table.relevance[table.phrases.index("wipe the board"), CONTACT_STATE_NAMES.index("jammed")]
    )


def test_training_orders_contact_states_per_phrase(tiny_text_encoder_dir):
    v = _verifier(tiny_text_encoder_dir)
    latents, states = _synthetic_latents(24)
    names = list(CONTACT_STATE_NAMES)

    def mean_reward(state: str, phrase: str) -> float:
        with torch.no_grad():
            return float(v.reward(latents[states == names.index(state)], phrase).mean())

    before = mean_reward("firm", "wipe the board") - mean_reward("light", "wipe the board")
    losses = train_tactile_alignment(
        v, latents, states, steps=150, batch_size=64, learning_rate=3e-3, show_progress=False
    )
    assert losses[-1] < losses[0]
    after = mean_reward("firm", "wipe the board") - mean_reward("light", "wipe the board")
    assert after > 0.1 and after > before
    assert mean_reward("light", "wipe the board") > mean_reward("no_contact", "wipe the board")
    assert mean_reward("holding", "grasp lightly") > mean_reward("squeezing", "grasp lightly")
    assert mean_reward("squeezing", "grasp heavily") > mean_reward("holding", "grasp heavily")
    assert mean_reward("aligned", "insert the peg") > mean_reward("jammed", "insert the peg")
    # the aligned description beats a mismatched one on the same latents
    assert mean_reward("jammed", "jammed insertion") > mean_reward("jammed", "firm contact")
    for phrase, table in PHRASE_RELEVANCE.items():
        best = max(table, key=table.get)
        worst = min(table, key=table.get)
        assert mean_reward(best, phrase) > mean_reward(worst, phrase), phrase


def test_alignment_save_load_round_trip(tiny_text_encoder_dir, tmp_path):
    v = _verifier(tiny_text_encoder_dir).eval()
    latent = torch.randn(3, 6, 12)
    v.save_pretrained(tmp_path)
    config = json.loads((tmp_path / "config.json").read_text())
    assert config["type"] == "tactile_alignment"
    assert config["latent_dim"] == 12
    saved = load_file(tmp_path / "model.safetensors")
    assert saved and not any(k.startswith("text_encoder.") for k in saved)
    loaded = load_tactile_verifier(tmp_path)
    assert isinstance(loaded, TactileAlignmentVerifier)
    torch.testing.assert_close(loaded.reward(latent, "wipe the board"), v.reward(latent, "wipe the board"))


def test_alignment_rejects_wrong_latent_shape(tiny_text_encoder_dir):
    v = _verifier(tiny_text_encoder_dir)
    with pytest.raises(ValueError, match="latent_dim"):
        v.reward(torch.randn(2, 6, 5), "wipe the board")


def test_anytouch2_clip_pooling_and_round_trip(tiny_clip_dir, tmp_path):
    cfg = AnyTouch2ClipConfig(
        clip_model_name="TinyCLIP-test",
        clip_pretrained=None,
        model_config_dir=tiny_clip_dir,
        save_frozen=True,
    )
    torch.manual_seed(0)
    v = AnyTouch2ClipVerifier(cfg).eval()
    full = torch.randn(2, 398, 16, requires_grad=True)  # CLS + 5 sensor tokens + 392 patches
    v.reward(full, "grasp lightly").sum().backward()
    assert full.grad[:, 0].abs().sum() > 0 and full.grad[:, 1:].abs().sum() == 0  # the CLS path
    patches = torch.randn(2, 196, 16, requires_grad=True)
    r = v.reward(patches, "grasp lightly")
    r.sum().backward()
    assert (patches.grad.abs().sum(-1) > 0).all()  # mean over patch tokens
    v.save_pretrained(tmp_path)
    assert json.loads((tmp_path / "config.json").read_text())["type"] == "anytouch2_clip"
    loaded = load_tactile_verifier(tmp_path)
    torch.testing.assert_close(loaded.reward(patches.detach(), "grasp lightly"), r.detach())
