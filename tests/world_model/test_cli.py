import json
import sys

import pytest
from conftest import make_dataset, tiny_config

from lerobot_vital.scripts import eval_world_model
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
    # the finished run's output_dir refuses to resume on other data, and keeps its model
    cfg.dataset_root = str(make_dataset(tmp_path / "other", num_episodes=3).root)
    cfg.cache.cache_dir = str(tmp_path / "cache_other")
    with pytest.raises(ValueError, match=r"output_dir=.*num_episodes=4.*num_episodes=3"):
        run_training(cfg)
    assert load_world_model(tmp_path / "out" / "pretrained_model").image_keys == model.image_keys
