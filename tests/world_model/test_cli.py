import json
import sys

import numpy as np
import pytest
from conftest import make_dataset, random_branches, tiny_config

from lerobot_vital.scripts import eval_world_model
from lerobot_vital.verifiers.candidates import CandidateSets
from lerobot_vital.world_model import load_world_model
from lerobot_vital.world_model.pipeline import TrainWorldModelConfig, run_training
from lerobot_vital.world_model.trainer import AutoencoderTrainConfig, DynamicsTrainConfig


@pytest.mark.slow
def test_train_then_eval_commands(tiny_dataset, tmp_path, monkeypatch):
    cfg = TrainWorldModelConfig(
        dataset_root=str(tiny_dataset.root),
        repo_id="test/tiny_wm",
        output_dir=str(tmp_path / "out"),
        model=tiny_config(),
        autoencoder=AutoencoderTrainConfig(steps=10, batch_size=4, log_every=5, save_every=10),
        dynamics=DynamicsTrainConfig(
            steps=10, batch_size=4, log_every=5, save_every=5, val_every=5, val_windows=8
        ),
        num_val_episodes=1,
    )
    cfg.cache.cache_dir = str(tmp_path / "cache")
    _, info = run_training(cfg)
    assert len(info["val_episodes"]) == 1 and "improvement/2" in info["held_out"]
    model = load_world_model(tmp_path / "out" / "pretrained_model")
    assert model.image_keys == tiny_config().image_keys
    monkeypatch.setattr(
        sys,
        "argv",
        [
            "eval",
            f"--model_path={tmp_path / 'out' / 'pretrained_model'}",
            f"--dataset_root={tiny_dataset.root}",
            f"--output_dir={tmp_path / 'eval'}",
            f"--cache.cache_dir={tmp_path / 'cache'}",
            "--max_windows=4",
            "--fid=false",
        ],
    )
    eval_world_model.main()
    metrics = json.loads((tmp_path / "eval" / "metrics.json").read_text())
    assert metrics["episodes"] == info["val_episodes"]
    assert "observation.images.gelsight/height_mae" in metrics["copy_last"]
    assert (tmp_path / "eval" / "rollout.png").stat().st_size > 1000
    # the same model compared with itself, paired over the same windows: every difference is zero
    argv = [a.replace(str(tmp_path / "eval"), str(tmp_path / "eval2")) for a in sys.argv]
    monkeypatch.setattr(sys, "argv", [*argv, f"--compare_to={tmp_path / 'eval'}"])
    eval_world_model.main()
    comparison = json.loads((tmp_path / "eval2" / "comparison.json").read_text())
    epe = comparison["observation.images.gelsight/flow_epe"]
    assert epe["n"] == 4 and epe["mean"] == pytest.approx(0.0, abs=1e-9)
    assert metrics["model"]["observation.images.gelsight/flow_epe_se"] >= 0
    # with candidate branches: how much of what differs between one step's candidates it imagines
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (2, 2, 2 * model.block_size, model.config.action_dim))
    branches = random_branches(model, actions, np.ones((2, 2), bool))
    cam = model.camera_keys[0]
    sets = CandidateSets(
        {cam: branches.end[cam]},
        np.zeros((2, 2), np.float32),
        ["t"] * 2,
        np.zeros(2, np.int64),
        np.arange(2),
        branches=branches,
    )
    path = sets.save(tmp_path / "branches" / "seed_0.npz")
    argv = [a.replace(str(tmp_path / "eval2"), str(tmp_path / "eval3")) for a in argv]
    monkeypatch.setattr(sys, "argv", [*argv, f"--branches=[{path.parent}]"])
    eval_world_model.main()
    siblings = json.loads((tmp_path / "eval3" / "metrics.json").read_text())["siblings"]
    assert siblings["num_candidates"] == 4 and siblings["num_steps"] == 2
    assert siblings["sibling_rms/2/state"] > 0 and siblings["sibling_r2/2/observation.images.gelsight"] <= 1
    bare = CandidateSets(sets.frames, sets.progress, sets.texts, sets.seeds, sets.steps)
    monkeypatch.setattr(sys, "argv", [*argv, f"--branches=[{bare.save(tmp_path / 'bare.npz')}]"])
    with pytest.raises(SystemExit, match="without their branches"):
        eval_world_model.main()
    # the finished run's output_dir refuses to resume on other data, and keeps its model
    cfg.dataset_root = str(make_dataset(tmp_path / "other", num_episodes=3).root)
    cfg.cache.cache_dir = str(tmp_path / "cache_other")
    with pytest.raises(ValueError, match=r"output_dir=.*num_episodes=4.*num_episodes=3"):
        run_training(cfg)
    assert load_world_model(tmp_path / "out" / "pretrained_model").image_keys == model.image_keys


@pytest.mark.slow
def test_fine_tune_the_dynamics_on_candidate_branches(tiny_dataset, tmp_path):
    """A trained world model's dynamics trains on recorded candidate branches (their real futures under
    the executed actions), its encoders and decoders left as they are."""
    import numpy as np
    import torch

    from lerobot_vital.verifiers.candidates import Branches, CandidateSets
    from lerobot_vital.world_model.cache import FRAMES_DIR, FrameCache, load_latent_cache
    from lerobot_vital.world_model.trainer import branch_windows

    def config(out, **kwargs):
        cfg = TrainWorldModelConfig(
            dataset_root=str(tiny_dataset.root),
            repo_id="test/tiny_wm",
            output_dir=str(tmp_path / out),
            model=tiny_config(),
            autoencoder=AutoencoderTrainConfig(steps=4, batch_size=4, log_every=2, save_every=4),
            num_val_episodes=1,
            **kwargs,
        )
        cfg.cache.cache_dir = str(tmp_path / "cache")
        return cfg

    dyn = dict(batch_size=4, log_every=2, save_every=3, val_every=0)
    _, first = run_training(config("base", dynamics=DynamicsTrainConfig(steps=3, **dyn)))
    base_dir = tmp_path / "base" / "pretrained_model"
    base = load_world_model(base_dir)

    # branches of episode 0 from frames 0, 4 and 8: its own actions over two blocks of two; the last one
    # marked as ended early
    frames = FrameCache(tmp_path / "cache" / FRAMES_DIR)
    ep = (frames.episode_index == 0).nonzero().flatten()
    keys = [*base.image_keys, base.state_key]

    def stored(index):
        out = {}
        for k in keys:
            if k == base.state_key:
                out[k] = frames.state[index].numpy()
            else:
                out[k] = (frames.images(k, index) * 255).round().to(torch.uint8).numpy()
        return out

    starts = ep[torch.tensor([0, 4, 8])]
    point = {
        name: {k: v[:, None] if name != "start" else v for k, v in stored(starts + offset).items()}
        for name, offset in (("start", 0), ("mid", 2), ("end", 4))
    }
    actions = frames.action[starts[:, None] + torch.arange(4)].numpy()[:, None]
    branches = Branches(
        point["start"], point["mid"], point["end"], actions, np.array([[True], [True], [False]])
    )
    cam = base.camera_keys[0]
    sets = CandidateSets(
        {cam: point["end"][cam]},
        np.zeros((3, 1), np.float32),
        ["t"] * 3,
        np.zeros(3, np.int64),
        starts.numpy(),
        branches=branches,
    )
    path = sets.save(tmp_path / "branches" / "seed_0.npz")
    assert CandidateSets.load(tmp_path / "branches").branches.keys == sorted(keys)

    # the windows hold what the latent cache holds for the same frames (encoded as at steering time)
    tokens, norm_actions, states, step = branch_windows(base, branches)
    assert len(norm_actions) == 2 and tokens[0].shape[:2] == (2, 3)
    cached = load_latent_cache(first["latent_cache"])[cam]
    index = starts[:2, None] + torch.tensor([0, 2, 4])
    torch.testing.assert_close(tokens[0].float(), cached[index].float(), atol=2e-2, rtol=0)
    torch.testing.assert_close(
        norm_actions,
        base.normalize_actions(frames.action[starts[:2, None] + torch.arange(4)]).reshape(2, 2, -1),
    )
    torch.testing.assert_close(states, base.normalize_state(frames.state[index]))

    cfg = config(
        "tuned",
        dynamics=DynamicsTrainConfig(steps=3, branch_fraction=1.0, **dyn),
        init_from=str(base_dir),
        branches=[str(path)],
    )
    _, info = run_training(cfg)
    assert info["num_branches"] == 2 and info["init_from"] == str(base_dir)
    tuned = load_world_model(tmp_path / "tuned" / "pretrained_model")
    base_state, tuned_state = base.state_dict(), tuned.state_dict()
    for name, value in base_state.items():
        if name.startswith("dynamics."):
            continue
        torch.testing.assert_close(tuned_state[name], value, msg=name)
    assert any(not torch.equal(tuned_state[n], v) for n, v in base_state.items() if n.startswith("dynamics."))
    # sets without branches are refused by name
    with pytest.raises(ValueError, match="without their branches"):
        bare = CandidateSets(sets.frames, sets.progress, sets.texts, sets.seeds, sets.steps)
        run_training(
            config(
                "bare",
                init_from=str(base_dir),
                branches=[str(bare.save(tmp_path / "bare.npz"))],
                dynamics=DynamicsTrainConfig(steps=1, **dyn),
            )
        )
