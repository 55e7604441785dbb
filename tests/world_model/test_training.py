import json

import numpy as np
import pytest
import torch
from conftest import TACTILE, make_dataset, random_branches, tiny_config

from lerobot_vital.world_model import VitalWorldModel
from lerobot_vital.world_model.cache import (
    FRAMES_DIR,
    CacheConfig,
    FrameCache,
    build_frame_cache,
    build_latent_cache,
    load_latent_cache,
)
from lerobot_vital.world_model.evaluation import latent_rollout_errors, sliding_window_image_metrics
from lerobot_vital.world_model.losses import ActionNoiser, within_group
from lerobot_vital.world_model.pipeline import set_stats_from_frames
from lerobot_vital.world_model.trainer import (
    AutoencoderTrainConfig,
    BranchWindows,
    DynamicsTrainConfig,
    RolloutLoss,
    branch_steps,
    branch_windows,
    split_episodes,
    train_autoencoder,
    train_dynamics,
)


def _frames(model, dataset, root, chunk=16):
    cfg = CacheConfig(chunk_size=chunk, batch_size=8)
    build_frame_cache(dataset, root, model.image_keys, "observation.state", "action", 16, cfg)
    return FrameCache(root / FRAMES_DIR), cfg


def test_missing_tactile_key_lists_available_keys(tmp_path):
    ds = make_dataset(tmp_path / "ds", num_episodes=1, length=4, with_tactile=False)
    model = VitalWorldModel(tiny_config())
    with pytest.raises(KeyError, match=r"observation\.images\.gelsight.*observation\.images\.front"):
        _frames(model, ds, tmp_path / "cache")


def test_cache_resumes_after_interruption(tiny_dataset, tmp_path):
    model = VitalWorldModel(tiny_config()).eval()
    frames, cfg = _frames(model, tiny_dataset, tmp_path)
    assert frames.num_frames == 96 and len(frames.files) == 6
    out = build_latent_cache(model, frames, tmp_path, cfg)
    full = load_latent_cache(out)
    chunk = out / "chunk-00003.safetensors"
    mtimes = {p.name: p.stat().st_mtime_ns for p in out.glob("chunk-*")}
    chunk.unlink()  # as if the run had been killed before writing chunk 3
    (out / "chunk-00004.safetensors.tmp").write_bytes(b"partial")
    with pytest.raises(FileNotFoundError, match="chunk-00003"):
        load_latent_cache(out)
    assert build_latent_cache(model, frames, tmp_path, cfg) == out
    resumed = load_latent_cache(out)
    for k in full:
        torch.testing.assert_close(resumed[k], full[k])
    for p in out.glob("chunk-*.safetensors"):
        if p.name != chunk.name:
            assert p.stat().st_mtime_ns == mtimes[p.name], f"{p.name} was re-encoded"
    # A later run with another chunk size (e.g. the eval command's default) reuses the existing layout.
    import dataclasses

    other = dataclasses.replace(cfg, chunk_size=cfg.chunk_size * 2)
    build_frame_cache(tiny_dataset, tmp_path, model.image_keys, "observation.state", "action", 16, other)
    assert FrameCache(tmp_path / FRAMES_DIR).chunk_size == cfg.chunk_size
    assert build_latent_cache(model, frames, tmp_path, other) == out
    for k, v in load_latent_cache(out).items():
        torch.testing.assert_close(v, full[k])
    # windows are clamped at episode starts
    w = frames.window_index(torch.tensor([24, 25, 30]), 4)
    assert w.tolist() == [[24, 24, 24, 24], [24, 24, 24, 25], [27, 28, 29, 30]]


def test_action_noiser_masks_and_noises():
    noiser = ActionNoiser(100, p=0.05)
    a = torch.zeros(2000, 14)
    g = torch.Generator().manual_seed(0)
    assert torch.equal(noiser(a, 0.0, g), a)
    out = noiser(a, 0.5, g)
    noised = (out.abs().sum(1) > 0).float().mean()
    assert 0.4 < noised < 0.6


def test_losses_fall_and_training_resumes_exactly(tiny_dataset, tmp_path):
    torch.manual_seed(0)
    model = VitalWorldModel(tiny_config()).eval()
    frames, cfg = _frames(model, tiny_dataset, tmp_path / "cache")
    train_eps, val_eps = split_episodes(frames.episode_index, 1, seed=0)
    set_stats_from_frames(model, frames, train_eps)
    ae_cfg = AutoencoderTrainConfig(
        steps=60, batch_size=8, lr=3e-3, log_every=10, save_every=30, foreground_weight=5.0
    )
    ae = train_autoencoder(model, frames, train_eps, ae_cfg, tmp_path / "ck_ae")
    assert sum(ae[-10:]) / 10 < 0.7 * sum(ae[:5]) / 5
    latents = load_latent_cache(build_latent_cache(model, frames, tmp_path / "cache", cfg))
    dcfg = DynamicsTrainConfig(
        steps=40,
        batch_size=8,
        rollout_horizons=[3, 4, 5],
        lr_transformer=1e-3,
        lr_action_and_pos=1e-3,
        lr_proj_and_heads=1e-3,
        log_every=10,
        save_every=20,
        val_every=0,
    )
    state0 = {k: v.clone() for k, v in model.dynamics.state_dict().items()}
    losses = train_dynamics(model, latents, frames, train_eps, dcfg, tmp_path / "ck_a", seed=1)
    assert sum(losses[-8:]) / 8 < 0.8 * sum(losses[:4]) / 4
    final_a = {k: v.clone() for k, v in model.dynamics.state_dict().items()}
    # same run, interrupted after 20 steps and resumed from its checkpoint
    model.dynamics.load_state_dict(state0)
    train_dynamics(model, latents, frames, train_eps, dcfg, tmp_path / "ck_b", seed=1, stop_at=13)
    model.dynamics.load_state_dict(state0)  # the checkpoint, not the live weights, must carry the state
    train_dynamics(model, latents, frames, train_eps, dcfg, tmp_path / "ck_b", seed=1)
    for k, v in model.dynamics.state_dict().items():
        torch.testing.assert_close(v, final_a[k], rtol=0, atol=0, msg=k)
    assert (tmp_path / "ck_b" / "last").read_text() == "00000040"
    # batches of whole steering steps of candidate branches, with the sibling loss
    f, a = model.block_size, model.config.action_dim
    complete = np.array([[True, True, True], [True, False, False], [True, True, False], [True, True, True]])
    acts = np.random.default_rng(3).uniform(-1, 1, (4, 3, 2 * f, a))
    windows = branch_windows(model, random_branches(model, acts, complete, seed=4))
    scfg = DynamicsTrainConfig(
        steps=4,
        batch_size=8,
        log_every=2,
        save_every=4,
        val_every=0,
        branch_fraction=1.0,
        branch_batches="steps",
        branch_steps_per_batch=2,
        branch_focus=0.5,
        sibling_loss_weight=10.0,
    )
    before = {k: v.clone() for k, v in model.dynamics.state_dict().items()}
    sib = train_dynamics(model, latents, frames, train_eps, scfg, tmp_path / "ck_s", seed=1, branches=windows)
    assert len(sib) == 4 and np.isfinite(sib).all()
    assert any(not torch.equal(v, before[k]) for k, v in model.dynamics.state_dict().items())
    errs = latent_rollout_errors(model, latents, frames, val_eps, num_chunks=2)
    assert errs["latent_mse/2"] > 0 and errs["copy_mse/2"] > 0
    res = sliding_window_image_metrics(model, latents, frames, val_eps, max_windows=4, compute_fid=False)
    assert {
        "observation.images.front/psnr",
        "observation.images.front/fg_mse",
        f"{TACTILE}/flow_epe",
        f"{TACTILE}/height_rmse",
    } <= set(res["model"])
    assert (
        res["model"][f"{TACTILE}/flow_epe_se"] >= 0 and "observation.images.front/psnr_se" in res["copy_last"]
    )
    json.dumps(res)


def test_foreground_weight_counts_the_moving_pixels():
    from lerobot_vital.world_model.losses import foreground_mask, reconstruction_loss
    from lerobot_vital.world_model.metrics import foreground_mse, mse

    background = torch.full((3, 16, 16), 0.1)
    target = background.expand(2, -1, -1, -1).clone()
    target[:, :, 6:9, 6:9] = 0.9  # a small object on the table
    missed = background.expand(2, -1, -1, -1).clone()  # a decoder that draws the table only
    mask = foreground_mask(target, background)
    assert mask.shape == (2, 1, 16, 16) and int(mask.sum()) == 2 * 9
    plain = reconstruction_loss(missed, target, 0.0)
    torch.testing.assert_close(reconstruction_loss(missed, target, 0.0, torch.ones_like(mask)), plain)
    weighted = reconstruction_loss(missed, target, 1.0, 1 + 10 * mask)
    assert weighted > 5 * reconstruction_loss(missed, target, 1.0)
    fg = foreground_mse(missed, target, background)
    torch.testing.assert_close(fg, torch.full((2,), 0.64))
    assert (mse(missed, target) < 0.03).all()  # the whole-frame MSE hides the miss
    assert foreground_mse(background[None], background[None], background).isnan().all()


def test_frame_cache_background_is_the_static_scene(tiny_dataset, tmp_path):
    model = VitalWorldModel(tiny_config())
    frames, _ = _frames(model, tiny_dataset, tmp_path)
    key = "observation.images.front"
    bg = frames.background(key)
    assert bg.shape == (3, 16, 16)
    assert (bg - 0.1).abs().max() < 0.1  # the blob moves, so the median is close to the 0.1 backdrop
    from lerobot_vital.world_model.losses import foreground_mask

    img = frames.images(key, torch.tensor([0]))
    mask = foreground_mask(img, bg)[0, 0]
    assert 0 < mask.float().mean() < 0.5  # the blob, not the backdrop
    assert img[0, 0][mask.bool()].mean() > img[0, 0][~mask.bool()].mean()
    with pytest.raises(ValueError, match="foreground_weight"):
        AutoencoderTrainConfig(foreground_weight=-1)
    with pytest.raises(ValueError, match="foreground_threshold"):
        AutoencoderTrainConfig(foreground_threshold=0)


def test_encoder_fingerprint_ignores_threads_and_sees_every_weight():
    from lerobot_vital.world_model.cache import encoder_fingerprint

    model = VitalWorldModel(tiny_config())
    # a tensor large enough for torch to reduce it in parallel (a sum of it rounds differently per thread count)
    model.rgb_encoder.register_buffer(
        "probe", torch.randn(500_000, generator=torch.Generator().manual_seed(0))
    )
    threads = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        one = encoder_fingerprint(model)
        torch.set_num_threads(2)
        assert encoder_fingerprint(model) == one
    finally:
        torch.set_num_threads(threads)
    with torch.no_grad():
        weight = next(p for p in model.rgb_encoder.parameters() if p.numel() > 1)
        weight.view(-1)[-1] += 1e-3  # the last value of one tensor
    assert encoder_fingerprint(model) != one


def test_sibling_r2_reads_what_differs_between_one_step_s_candidates():
    """A world model explains none of what differs between candidates that share their actions (it imagines
    them alike), and all of it for the state when the recorded futures are its own rollouts; steps with one
    complete candidate are left out."""
    from lerobot_vital.verifiers.candidates import stored_observation
    from lerobot_vital.world_model.evaluation import sibling_r2

    torch.manual_seed(0)
    model = VitalWorldModel(tiny_config()).eval()
    f, a = model.block_size, model.config.action_dim
    rng = np.random.default_rng(1)
    complete = np.array([[True, True, True], [True, False, False], [True, True, False]])

    x = torch.randn(6, 4)
    centred = within_group(x, torch.tensor([0, 0, 0, 5, 5, 9]))
    torch.testing.assert_close(centred[:3].sum(0), torch.zeros(4, dtype=centred.dtype))
    torch.testing.assert_close(centred[5], torch.zeros(4, dtype=centred.dtype))

    same = np.repeat(rng.uniform(-1, 1, (3, 1, 2 * f, a)), 3, axis=1)
    out = sibling_r2(model, random_branches(model, same, complete))
    assert out["num_candidates"] == 5 and out["num_steps"] == 2  # the second step has one: left out
    for h in (1, 2):
        for key in [*model.image_keys, "state"]:
            assert out[f"sibling_rms/{h}/{key}"] > 0.05
            assert out[f"pred_rms/{h}/{key}"] < 1e-5
            assert abs(out[f"sibling_r2/{h}/{key}"]) < 1e-6

    own = rng.uniform(-1, 1, (3, 3, 2 * f, a))
    branches = random_branches(model, own, complete, seed=2)
    keys = [*model.image_keys, model.state_key]
    with torch.no_grad():
        for i in range(3):
            z = model.encode(stored_observation({k: branches.start[k][i : i + 1] for k in keys}))
            z = {k: v.repeat_interleave(3, 0) for k, v in z.items()}
            acts = torch.from_numpy(own[i]).float()
            mid = model.step(z, acts[:, :f])
            end = model.step(mid, acts[:, f:])
            branches.mid[model.state_key][i] = mid[model.state_key].numpy()
            branches.end[model.state_key][i] = end[model.state_key].numpy()
    out = sibling_r2(model, branches)
    for h in (1, 2):
        assert out[f"sibling_r2/{h}/state"] > 1 - 1e-4
        assert out[f"sibling_r2/{h}/{TACTILE}"] < 0.5  # random images: not its rollouts

    with pytest.raises(ValueError, match="two complete candidate"):
        sibling_r2(model, random_branches(model, own, np.eye(3, dtype=bool)))


def test_sibling_steps_and_loss_compare_one_step_s_candidates():
    """Branch batches of whole steps keep the steps with siblings; the focus keeps those whose final touch
    differs most between candidates; the sibling loss reads only what differs within a step."""
    torch.manual_seed(0)
    model = VitalWorldModel(tiny_config()).eval()
    f, a = model.block_size, model.config.action_dim
    step = torch.tensor([0, 0, 0, 1, 2, 2, 3, 3, 3])  # step 1 has one complete candidate
    spread = {0: 3.0, 2: 0.1, 3: 1.0}
    tokens = []
    for key in model.image_keys:
        t = torch.zeros(len(step), 3, 16, 16)
        if key == TACTILE:
            for s_, scale in spread.items():
                rows = step == s_
                t[rows, -1] = scale * torch.randn(int(rows.sum()), 16, 16)
        tokens.append(t.half())
    windows = BranchWindows(tokens, torch.zeros(len(step), 2, f * a), torch.zeros(len(step), 3, 8), step)
    as_steps = lambda members: [sorted(set(step[m].tolist())) for m in members]  # noqa: E731
    assert as_steps(branch_steps(model, windows)) == [[0], [2], [3]]
    assert as_steps(branch_steps(model, windows, focus=0.6)) == [[0], [3]]  # the smallest spread left out
    # the front camera does not differ at all: any two of its steps are kept, at the step order
    assert len(branch_steps(model, windows, focus=0.6, focus_key=model.camera_keys[0])) == 2
    with pytest.raises(KeyError, match="branch_focus_key"):
        branch_steps(model, windows, focus=0.5, focus_key="observation.images.top")
    lone = BranchWindows(tokens, windows.actions, windows.states, torch.arange(len(step)))
    with pytest.raises(ValueError, match="two complete candidate"):
        branch_steps(model, lone)
    with pytest.raises(ValueError, match="branch_batches"):
        DynamicsTrainConfig(sibling_loss_weight=1.0)
    with pytest.raises(ValueError, match="branch_focus"):
        DynamicsTrainConfig(branch_batches="steps", branch_focus=0.0)

    # targets = the model's own one-block predictions shifted by one offset per step: the sibling term is
    # zero; shifted per candidate: it adds its weight times the centred error
    group = torch.tensor([0, 0, 0, 1, 1, 2])
    start = [torch.randn(6, 16, 16) for _ in model.image_keys]
    acts = torch.randn(6, 1, f * a)
    st0 = torch.randn(6, 8)
    with torch.no_grad():
        preds, st1 = model.dynamics([s_.unsqueeze(1) for s_ in start], acts, st0.unsqueeze(1))
    shift = torch.randn(3, 1, 1)[group]
    target = [torch.stack([s_, p + shift], dim=1) for s_, p in zip(start, preds, strict=True)]
    states = torch.stack([st0, st1 + shift[:, 0]], dim=1)
    loss = RolloutLoss(model, state_weight=1.0)
    with torch.no_grad():
        plain, _ = loss(target, acts, states)
        sibling, _ = loss(target, acts, states, group, sibling_weight=10.0)
        torch.testing.assert_close(sibling, plain)
        jitter = torch.randn(6, 1, 1)
        target = [torch.stack([s_, p + shift + jitter], dim=1) for s_, p in zip(start, preds, strict=True)]
        plain, _ = loss(target, acts, states)
        sibling, _ = loss(target, acts, states, group, sibling_weight=10.0)
        centred = within_group(jitter.expand(-1, 16, 16), group).pow(2).mean() * len(model.image_keys)
        torch.testing.assert_close(sibling, plain + 10.0 * centred)
