import pytest
import torch
from conftest import TACTILE, tiny_config

from lerobot_vital.world_model import VitalWorldModel, load_world_model
from lerobot_vital.world_model.configuration import DynamicsConfig
from lerobot_vital.world_model.dynamics import LatentDynamics, frame_causal_mask


def _obs(model, b=3):
    obs = {k: torch.rand(b, 3, 16, 16) for k in model.camera_keys}
    obs[TACTILE] = torch.rand(b, 4, 3, 16, 16)  # a window; the trainable encoder uses the newest frame
    obs["observation.state"] = torch.randn(b, 8)
    return obs


def test_causal_mask_admits_no_look_ahead():
    torch.manual_seed(0)
    cfg = DynamicsConfig(
        proj_dim=8,
        action_hidden_dim=8,
        action_emb_dim=4,
        depth=2,
        num_heads=2,
        head_dim=4,
        mlp_dim=16,
        dropout=0.0,
        num_hist=3,
    )
    dyn = LatentDynamics(cfg, [(4, 6), (4, 5)], action_input_dim=6, state_dim=3).eval()
    tokens = [torch.randn(2, 3, 4, 6), torch.randn(2, 3, 4, 5)]
    actions, state = torch.randn(2, 3, 6), torch.randn(2, 3, 3)
    out = dyn.forward_frames(tokens, actions, state)
    changed = [t.clone() for t in tokens]
    changed[0][:, 2] += 5.0  # perturb the last frame only
    actions2 = actions.clone()
    actions2[:, 2] += 5.0
    out2 = dyn.forward_frames(changed, actions2, state)
    torch.testing.assert_close(out[:, :2], out2[:, :2])
    assert (out[:, 2] - out2[:, 2]).abs().max() > 1e-3  # the later frame does see it
    mask = frame_causal_mask(2, 3)
    assert mask[0, 3] == 0 and mask[3, 0] == 1 and mask[4, 5] == 1


def test_step_gradient_wrt_actions_is_finite_and_nonzero():
    model = VitalWorldModel(tiny_config()).eval()
    z = model.encode(_obs(model))
    actions = torch.randn(3, model.block_size, model.action_dim, requires_grad=True)
    nxt = model.step(z, actions)
    nxt[TACTILE].pow(2).mean().backward()
    assert torch.isfinite(actions.grad).all()
    assert actions.grad.abs().sum() > 0
    assert nxt[TACTILE].shape == z[TACTILE].shape
    assert nxt["observation.state"].shape == (3, 8)


def test_encode_decode_shapes_and_rollout():
    model = VitalWorldModel(tiny_config()).eval()
    z = model.encode(_obs(model, b=10))
    assert z["observation.images.front"].shape == (10, 16, 16)
    outs = model.rollout(z, torch.randn(10, 3 * model.block_size, 7))
    assert len(outs) == 3
    images = model.decode(outs[-1], [TACTILE])
    assert images[TACTILE].shape == (10, 3, 16, 16)
    assert 0 <= images[TACTILE].min() and images[TACTILE].max() <= 1
    with pytest.raises(ValueError, match="block_size"):
        model.rollout(z, torch.randn(10, 3, 7))
    with pytest.raises(KeyError, match="observation.images.gelsight"):
        model.encode({k: v for k, v in _obs(model).items() if k != TACTILE})


def test_save_load_round_trip(tmp_path):
    model = VitalWorldModel(tiny_config()).eval()
    model.set_normalization_stats(torch.arange(7.0), torch.ones(7) * 2, torch.zeros(8), torch.ones(8))
    model.save_pretrained(tmp_path / "wm", card_data={"note": "tiny"})
    import json

    assert json.loads((tmp_path / "wm" / "config.json").read_text())["type"] == "vital_world_model"
    assert "ViTaL" in (tmp_path / "wm" / "README.md").read_text()
    loaded = load_world_model(tmp_path / "wm")
    obs = _obs(model)
    a = torch.randn(3, model.block_size, 7)
    z1, z2 = model.encode(obs), loaded.encode(obs)
    for k in z1:
        torch.testing.assert_close(z1[k], z2[k])
    s1, s2 = model.step(z1, a), loaded.step(z2, a)
    for k in s1:
        torch.testing.assert_close(s1[k], s2[k])
    torch.testing.assert_close(loaded.action_mean, torch.arange(7.0))


def test_variants_by_config():
    vision = VitalWorldModel(tiny_config(tactile_key=None))
    assert vision.image_keys == ["observation.images.front", "observation.images.wrist"]
    assert vision.tactile_encoder is None
    tactile = VitalWorldModel(tiny_config(camera_keys=[]))
    assert tactile.image_keys == [TACTILE] and tactile.rgb_encoder is None
    with pytest.raises(ValueError, match="upsample_factors"):
        tiny_config(image_size=32)
