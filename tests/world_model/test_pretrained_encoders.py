import torch

from lerobot_vital.world_model.configuration import EncoderConfig
from lerobot_vital.world_model.encoders import AnyTouch2Encoder, DINOv3Encoder
from lerobot_vital.world_model.encoders.anytouch2 import AnyTouch2Model


def tiny_anytouch_config(path=None) -> EncoderConfig:
    return EncoderConfig(
        type="anytouch2",
        pretrained_path=path,
        image_size=32,
        num_frames=4,
        hidden_size=24,
        num_layers=2,
        num_heads=2,
        intermediate_size=48,
        patch_size=16,
        projection_dim=12,
    )


def published_keys(num_layers: int) -> dict[str, str]:
    """The checkpoint's key names (without the touch_mae_model. prefix), from the notes' layout."""
    keys = [
        "touch_model.embeddings.class_embedding",
        "touch_model.embeddings.patch_embedding.weight",
        "touch_model.embeddings.position_embedding.weight",
        "touch_model.pre_layrnorm.weight",
        "touch_model.pre_layrnorm.bias",
        "touch_model.post_layernorm.weight",
        "touch_model.post_layernorm.bias",
        "touch_projection.weight",
        "sensor_token",
        "new_position_ids",
    ]
    for i in range(num_layers):
        p = f"touch_model.encoder.layers.{i}."
        for m in (
            "self_attn.q_proj",
            "self_attn.k_proj",
            "self_attn.v_proj",
            "self_attn.out_proj",
            "layer_norm1",
            "layer_norm2",
            "mlp.fc1",
            "mlp.fc2",
        ):
            keys += [p + m + ".weight", p + m + ".bias"]
    return keys


def test_anytouch2_loads_published_layout_strictly(tmp_path):
    cfg = tiny_anytouch_config()
    shapes = {k: v.shape for k, v in AnyTouch2Model(cfg).state_dict().items()}
    assert set(shapes) == set(published_keys(2))
    assert shapes["touch_model.embeddings.patch_embedding.weight"] == (24, 3, 2, 16, 16)
    assert shapes["sensor_token"] == (20, 5, 24)
    assert shapes["touch_model.embeddings.position_embedding.weight"] == (1 + 2 * 4, 24)
    g = torch.Generator().manual_seed(0)
    ckpt = {}
    for k, s in shapes.items():
        ckpt["touch_mae_model." + k] = (
            torch.arange(s[-1]).expand(s).clone() if k == "new_position_ids" else torch.randn(s, generator=g)
        )
    ckpt["touch_mae_model.decoder_embed.weight"] = torch.randn(4, 4)  # dropped like the official loader
    ckpt["touch_mae_model.mask_token"] = torch.randn(1, 1, 24)
    torch.save(ckpt, tmp_path / "checkpoint-4frames.pth")
    enc = AnyTouch2Encoder(tiny_anytouch_config(str(tmp_path))).eval()
    torch.testing.assert_close(enc.model.sensor_token, ckpt["touch_mae_model.sensor_token"])
    frames = torch.rand(2, 4, 3, 20, 20)
    tokens = enc(frames, background=torch.rand(2, 3, 20, 20))
    assert tokens.shape == (2, 4, 12)  # newest temporal slice of 2x2 patches, projected
    all_tokens, pooled = enc.embed(frames)
    assert all_tokens.shape == (2, 1 + 5 + 2 * 4, 12) and pooled.shape == (2, 12)
    torch.testing.assert_close(all_tokens[:, -4:], enc(frames))
    # a checkpoint missing a key must fail the strict load
    del ckpt["touch_mae_model.sensor_token"]
    torch.save(ckpt, tmp_path / "checkpoint-4frames.pth")
    try:
        AnyTouch2Encoder(tiny_anytouch_config(str(tmp_path)))
    except RuntimeError as exc:
        assert "sensor_token" in str(exc)
    else:
        raise AssertionError("strict load accepted a checkpoint without sensor_token")


def test_dinov3_tiny_config_and_save_load(tmp_path):
    cfg = EncoderConfig(
        type="dinov3",
        image_size=224,
        hidden_size=32,
        intermediate_size=64,
        num_layers=2,
        num_heads=2,
        patch_size=16,
        num_register_tokens=4,
    )
    enc = DINOv3Encoder(cfg).eval()
    assert sum(p.numel() for p in enc.parameters()) < 60_000
    x = torch.rand(2, 3, 64, 64)
    tokens = enc(x)
    assert tokens.shape == (2, 196, 32)
    enc.model.save_pretrained(tmp_path / "dino")
    loaded = DINOv3Encoder(
        EncoderConfig(type="dinov3", image_size=224, pretrained_path=str(tmp_path / "dino"))
    ).eval()
    assert loaded.config.hidden_size == 32 and loaded.config.num_layers == 2
    torch.testing.assert_close(loaded(x), tokens)
