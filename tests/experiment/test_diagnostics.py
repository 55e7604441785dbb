import argparse

from lerobot_vital import VitalSteeredConfig
from lerobot_vital.experiment.diagnostics import add_common_arguments, component_overrides


def test_benchmark_flags_override_the_steered_policys_options(tmp_path):
    parser = argparse.ArgumentParser()
    add_common_arguments(parser, str(tmp_path / "out.json"), episodes=2)
    flags = [
        f"--world_model={tmp_path}/wm",
        "--verifier_camera=observation.images.wrist",
        "--lookahead_noise=shared",
        "--lookahead_actions=planned",
        "--lookahead_draws=3",
    ]
    overrides = component_overrides(parser.parse_args(flags))
    assert overrides["world_model_path"] == str((tmp_path / "wm").resolve())
    config = VitalSteeredConfig(**overrides)
    assert (config.verifier_camera, config.lookahead_noise) == ("observation.images.wrist", "shared")
    assert (config.lookahead_actions, config.lookahead_draws) == ("planned", 3)
    assert component_overrides(parser.parse_args([])) == {}
