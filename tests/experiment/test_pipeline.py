import json
import shutil
from pathlib import Path

import draccus
import pytest

from lerobot_vital.experiment.base_policy import lerobot_train_policy_args, make_sim_diffusion_config
from lerobot_vital.experiment.pipeline import METHODS, ExperimentConfig, TaskRun
from lerobot_vital.experiment.report import (
    binomial_se,
    eval_episodes,
    mean_by_step,
    method_edit_shift,
    method_runtime,
    method_success,
    paired_differences,
    write_report,
)

ROOT = Path(__file__).parents[2]


@pytest.mark.parametrize(
    "name",
    [
        "paper",
        "quickstart",
        "wipe_bundle",
        "insertion_bundle",
        "pipette_bundle",
        "wipe_rollouts",
        "verifiers_demos",
        "cpu",
    ],
)
def test_shipped_experiment_configs_parse(name):
    cfg = draccus.parse(
        ExperimentConfig, config_path=str(ROOT / "configs" / "experiment" / f"{name}.yaml"), args=[]
    )
    assert set(cfg.methods) <= set(METHODS) and "vital" in cfg.methods and "base" in cfg.methods


def test_bad_config_names_the_field():
    with pytest.raises(ValueError, match="tasks: unknown task 'cook'"):
        ExperimentConfig(tasks=["cook"])
    with pytest.raises(ValueError, match="methods: unknown method"):
        ExperimentConfig(methods=["magic"])


def test_train_args_match_the_config_object():
    args = lerobot_train_policy_args(64)
    cfg = make_sim_diffusion_config(64)
    assert "--policy.horizon=16" in args and cfg.horizon == 16 and cfg.n_action_steps == 8
    features = json.loads(next(a for a in args if a.startswith("--policy.input_features=")).split("=", 1)[1])
    assert sorted(features) == sorted(cfg.input_features)
    assert "observation.images.gelsight" not in features  # vision-only base (the paper's main setting)
    assert "observation.images.gelsight" in make_sim_diffusion_config(64, visuo_tactile=True).input_features


def test_eval_command_is_a_lerobot_eval_of_the_steered_policy(tmp_path):
    tr = TaskRun(ExperimentConfig(root=str(tmp_path), tasks=["pipette"]), "pipette")
    cmd = tr.eval_command("visual_lookahead_8", "blue", tmp_path / "out")
    assert cmd[0].endswith("lerobot-eval")
    assert "--policy.type=vital_steered" in cmd and "--policy.mode=visual_lookahead" in cmd
    assert "--policy.lookahead_horizon=8" in cmd and "--env.goal=blue" in cmd
    assert any(a.endswith("pipette.yaml") for a in cmd)
    assert not any(
        a.startswith("--policy.world_model_path") for a in tr.eval_command("base", "blue", tmp_path)
    )


def test_demo_trained_and_rollout_trained_models_live_apart(tmp_path):
    demos = TaskRun(ExperimentConfig(root=str(tmp_path), tasks=["wipe"], rollout_checkpoints=0), "wipe")
    full = TaskRun(ExperimentConfig(root=str(tmp_path), tasks=["wipe"]), "wipe")
    assert demos.world_model().parent.parent.name == "world_model_demos"
    assert demos.verifier("visual").parent.name == "verifiers_demos"
    assert (
        full.world_model().parent.parent.name == "world_model"
        and full.verifier("visual").parent.name == "verifiers"
    )
    # each evaluation steers with the models of its own data
    assert f"--policy.world_model_path={demos.world_model()}" in demos.eval_command(
        "vital", "black", tmp_path
    )
    assert f"--policy.tactile_verifier_path={full.verifier('tactile')}" in full.eval_command(
        "vital", "black", tmp_path
    )


def test_an_evaluation_variant_goes_beside_the_main_run(tmp_path):
    cfg = ExperimentConfig(
        root=str(tmp_path),
        tasks=["wipe"],
        eval_name="eval_gate",
        eval_args=["--policy.min_visual_spread=0.05"],
    )
    tr = TaskRun(cfg, "wipe")
    out = tr.eval_dir("vital", "black")
    assert out == tmp_path / "wipe" / "eval_gate" / "vital" / "black"
    assert tr.eval_command("vital", "black", out)[-1] == "--policy.min_visual_spread=0.05"


def test_report_aggregates_episode_logs_and_traces(tmp_path):
    cfg = ExperimentConfig(root=str(tmp_path / "runs"), tasks=["wipe"], results_dir=str(tmp_path / "results"))
    tr = TaskRun(cfg, "wipe")
    outcomes = {"orange": [(1, 1), (1, 0), (0, 1), (1, 1)], "black": [(1, 1), (0, 0), (1, 1), (1, 0)]}
    for goal, rows in outcomes.items():
        out = tr.eval_dir("vital", goal)
        out.mkdir(parents=True)
        (out / "eval_info.json").write_text("{}")
        Path(f"{out}.episodes.jsonl").write_text(
            "".join(
                json.dumps(
                    {
                        "visual_success": v,
                        "contact_success": c,
                        "is_success": v and c,
                        "grasped_steps": 3 * v,
                        "steps": 8 - 4 * c,
                        "progress": 0.5 * c,
                        "erased": 0.25 * c,
                    }
                )
                + "\n"
                for v, c in rows
            )
        )
        shifts = ([0.1] * 6 + [0.4], [0.3] * 6 + [0.0], [0.0] * 7)  # the last step was not edited
        Path(f"{out}.trace.jsonl").write_text(
            "".join(
                json.dumps({"timing_ms": {"total": t, "sampling": 1.0}, "edit_shift": e}) + "\n"
                for t, e in zip((10.0, 30.0, 20.0), shifts, strict=True)
            )
        )
        videos = out / "videos" / "vital_sim_0"
        videos.mkdir(parents=True)
        for i in (10, 2, 1):  # lerobot-eval numbers episodes without padding
            (videos / f"eval_episode_{i}.mp4").write_bytes(f"{goal}{i}".encode())
    # an interrupted evaluation (one goal without eval_info.json) is left out of every table and the videos
    for goal in ("orange", "black"):
        out = tr.eval_dir("naive_fusion", goal)
        (out / "videos").mkdir(parents=True)
        (out / "videos" / "eval_episode_0.mp4").write_bytes(b"partial")
        Path(f"{out}.episodes.jsonl").write_text(json.dumps({"is_success": 1}) + "\n")
        Path(f"{out}.trace.jsonl").write_text(json.dumps({"timing_ms": {"total": 5.0}}) + "\n")
    (tr.eval_dir("naive_fusion", "orange") / "eval_info.json").write_text("{}")
    assert method_success(tr, "naive_fusion") is None and method_runtime(tr, "naive_fusion") is None
    row = method_success(tr, "vital")
    assert row["n"] == 8 and row["overall"] == 50.0 and row["visual"] == 75.0 and row["contact"] == 62.5
    assert row["progress"] == pytest.approx(31.25)  # mean final progress, %
    assert row["erased"] == pytest.approx(15.625)  # mean share of the goal's marks erased, %
    assert row["grasped"] == 75.0  # episodes that held the object for at least one step
    assert "erased_by_step" not in row  # logs written before the traces
    assert row["held"] == 50.0  # ... and for at least half of their steps (3 of 4 yes, 3 of 8 no)
    assert row["overall_se"] == pytest.approx(binomial_se(4, 8)) == pytest.approx(17.68, abs=0.01)
    assert method_runtime(tr, "vital")["total"] == 20.0
    shift = method_edit_shift(tr, "vital")  # two edited steps per goal
    assert (
        shift["steps"] == 4 and shift["dx"] == pytest.approx(0.2) and shift["gripper"] == pytest.approx(0.2)
    )
    assert method_success(tr, "base") is None
    data = write_report(cfg)
    assert data["tasks"]["wipe"]["success"]["vital"]["overall"] == 50.0
    assert (tmp_path / "results" / "experiment.md").read_text().count("| wipe | vital |") == 3  # 3 tables
    assert (tmp_path / "results" / "success.png").stat().st_size > 0
    assert data["videos"] == {"wipe": ["videos/wipe_vital_black_0.mp4", "videos/wipe_vital_orange_0.mp4"]}
    assert (tmp_path / "results" / "videos" / "wipe_vital_orange_0.mp4").read_bytes() == b"orange1"
    assert "videos/wipe_vital_black_0.mp4" in (tmp_path / "results" / "experiment.md").read_text()
    assert "| wipe | vital | 0.200 | 0.200 | 0.200 |" in (tmp_path / "results" / "experiment.md").read_text()
    # verifier and world-model evaluations of the task show up as tables
    (tr.verifiers / "eval").mkdir(parents=True)
    acc = {
        "gt": {"accuracy": 0.9, "se": 0.05, "pairs": 40},
        "pred": {"accuracy": 0.75, "se": 0.07, "pairs": 40},
    }
    (tr.verifiers / "eval" / "preference_accuracy.json").write_text(
        json.dumps({"results": {"wipe": {"tactile": acc}}})
    )
    (tr.world_models / "eval" / "joint").mkdir(parents=True)
    (tr.world_models / "eval" / "joint" / "metrics.json").write_text(
        json.dumps({"latent_rollout": {"state_mse/2": 0.0125}, "model": {}})
    )
    write_report(cfg)
    md = (tmp_path / "results" / "experiment.md").read_text()
    assert "| wipe | tactile | 90.0 ± 5.0 (40) | 75.0 ± 7.0 (40) |" in md
    assert "| wipe | joint | n/a | 0.0125 | n/a |" in md


def test_eval_command_of_a_shipped_bundle(tmp_path):
    cfg = ExperimentConfig(
        root=str(tmp_path), tasks=["wipe"], use_bundle=True, bundle_dir=str(tmp_path / "b")
    )
    tr = TaskRun(cfg, "wipe")
    cmd = tr.eval_command("vital", "orange", tmp_path / "out")
    assert f"--policy.path={tmp_path / 'b' / 'wipe'}" in cmd and "--policy.mode=vital" in cmd
    assert not any(a.startswith(("--policy.type", "--policy.base_policy_path")) for a in cmd)
    with pytest.raises(FileNotFoundError, match="use_bundle: no steered-policy bundle"):
        tr.stage_eval()
    # also when the evaluations name their own visual verifier (no bundle part is read up front then)
    tr.cfg.eval_args = ["--policy.visual_verifier_path=/some/frame_verifier"]
    with pytest.raises(FileNotFoundError, match="use_bundle: no steered-policy bundle"):
        tr.stage_eval()


def _saved_bundle(directory: Path, settings: dict | None = None, **part_configs) -> Path:
    """A steered-policy folder laid out as ``save_pretrained`` writes it: its config names each part by
    its relative folder and holds the steering ``settings``, and each part holds ``part_configs[name]`` as
    its config (the phase plan a file)."""
    directory.mkdir(parents=True)
    fields = {"world_model": "world_model_path", "visual_verifier": "visual_verifier_path"}
    fields["tactile_verifier"] = "tactile_verifier_path"
    config = {
        "type": "vital_steered",
        "phase_plan_path": "phase_plans.yaml",
        "tactile_world_model_path": None,
        **(settings or {}),
    }
    (directory / "phase_plans.yaml").write_text("task: wipe\n")
    for part, field_name in fields.items():
        (directory / part).mkdir()
        (directory / part / "config.json").write_text(json.dumps(part_configs.get(part, {})))
        config[field_name] = part
    (directory / "config.json").write_text(json.dumps(config))
    return directory


def test_methods_whose_lookahead_the_bundles_latent_head_cannot_read_are_skipped(
    tmp_path, monkeypatch, caplog
):
    _saved_bundle(tmp_path / "b" / "wipe", visual_verifier={"num_chunks": 2}, world_model={"block_size": 8})

    def evaluated(**kw):
        cfg = ExperimentConfig(
            root=str(tmp_path), tasks=["wipe"], use_bundle=True, bundle_dir=str(tmp_path / "b"), **kw
        )
        tr, jobs = TaskRun(cfg, "wipe"), []
        monkeypatch.setattr(tr, "run_parallel", lambda js, workers: jobs.extend(log for _, log in js))
        tr.stage_eval()
        return {log.removeprefix("eval_").rsplit("_", 1)[0] for log in jobs}

    methods = [
        "base",
        "visual_lookahead_8",
        "visual_lookahead_16",
        "tactile_sampling",
        "naive_fusion",
        "vital",
    ]
    with caplog.at_level("WARNING"):
        assert evaluated(methods=methods) == set(methods) - {"visual_lookahead_8"}
    assert "skipping visual_lookahead_8 on wipe" in caplog.text and "16-step lookahead" in caplog.text
    # with a frame verifier named for every evaluation, the 8-step lookahead runs
    frame = ["--policy.visual_verifier_path=/some/frame_verifier"]
    assert evaluated(methods=methods, eval_args=frame) == set(methods)
    # the shipped wiping bundle's head reads both chunks of the 16-step lookahead
    shipped = TaskRun(
        ExperimentConfig(tasks=["wipe"], use_bundle=True, bundle_dir=str(ROOT / "checkpoints" / "vital_sim")),
        "wipe",
    )
    assert shipped.lookahead_needed()[0] == 16


def test_a_bundle_steers_the_visuo_tactile_base_trained_beside_it(tmp_path, monkeypatch, caplog):
    settings = {"mode": "vital", "num_candidates": 4, "guidance_scale": 5.0, "edit_steps": 2, "seed": None}
    bundle = _saved_bundle(
        tmp_path / "b" / "wipe", {**settings, "min_visual_spread": 0.1, "lookahead_draws": 2}
    )
    cfg = ExperimentConfig(
        root=str(tmp_path), tasks=["wipe"], use_bundle=True, bundle_dir=str(tmp_path / "b")
    )
    tr = TaskRun(cfg, "wipe")
    jobs = []
    monkeypatch.setattr(tr, "run_parallel", lambda js, workers: jobs.extend(log for _, log in js))
    cfg.methods = ["base", "vital", "base_vt", "vital_vt"]
    with caplog.at_level("WARNING"):
        tr.stage_eval()
    assert sorted(jobs) == [
        "eval_base_black.log",
        "eval_base_orange.log",
        "eval_vital_black.log",
        "eval_vital_orange.log",
    ]
    assert (
        "skipping vital_vt on wipe: no base_vt checkpoint" in caplog.text and "'base_vt' stage" in caplog.text
    )

    tr.base_checkpoint("base_vt").mkdir(parents=True)
    jobs.clear()
    tr.stage_eval()
    assert len(jobs) == 8
    cmd = tr.eval_command("vital_vt", "orange", tmp_path / "out")
    assert "--policy.type=vital_steered" in cmd and not any(a.startswith("--policy.path") for a in cmd)
    for flag, part in [
        ("base_policy_path", tr.base_checkpoint("base_vt")),
        ("world_model_path", bundle / "world_model"),
        ("visual_verifier_path", bundle / "visual_verifier"),
        ("tactile_verifier_path", bundle / "tactile_verifier"),
        ("phase_plan_path", bundle / "phase_plans.yaml"),
    ]:
        assert f"--policy.{flag}={part}" in cmd
    # steered as the bundle steers its own base policy, the method's mode and the experiment's candidates aside
    flags = [a.split("=")[0].removeprefix("--policy.") for a in cmd]
    assert "seed" not in flags and flags.count("mode") == flags.count("num_candidates") == 1
    for setting in ["edit_steps=2", "guidance_scale=5.0", "min_visual_spread=0.1", "lookahead_draws=2"]:
        assert f"--policy.{setting}" in cmd
    assert f"--policy.num_candidates={cfg.num_candidates}" in cmd
    assert not any("world_model_path" in a for a in tr.eval_command("base_vt", "orange", tmp_path / "out"))
    assert f"--policy.path={bundle}" in tr.eval_command("vital", "orange", tmp_path / "out")

    # bundle_base=false: the vision-only base trained here, under the bundle's steering
    cfg.bundle_base = False
    jobs.clear()
    with caplog.at_level("WARNING"):
        tr.stage_eval()
    assert len(jobs) == 4 and "skipping vital on wipe: no base checkpoint" in caplog.text
    tr.base_checkpoint("base").mkdir(parents=True)
    cmd = tr.eval_command("vital", "orange", tmp_path / "out")
    assert not any(a.startswith("--policy.path") for a in cmd)
    assert f"--policy.base_policy_path={tr.base_checkpoint('base')}" in cmd
    assert f"--policy.world_model_path={bundle / 'world_model'}" in cmd and "--policy.edit_steps=2" in cmd


def test_mean_by_step_keeps_the_last_value_of_an_episode_that_ended_early():
    episodes = [
        {"trace_every": 10, "erased_trace": [0.0, 0.5, 1.0]},  # a success at step 30
        {"trace_every": 10, "erased_trace": [0.0, 0.1, 0.2, 0.4]},
    ]
    assert mean_by_step(episodes, "erased") == pytest.approx({"10": 0.0, "20": 30.0, "30": 60.0, "40": 70.0})
    assert mean_by_step([*episodes, {"erased": 0.3}], "erased") is None
    assert mean_by_step(episodes, "progress") is None


def test_an_earlier_checkpoint_is_evaluated_in_its_own_folder_while_training_goes_on(tmp_path):
    bundle = _saved_bundle(tmp_path / "b" / "wipe")
    cfg = ExperimentConfig(
        root=str(tmp_path), use_bundle=True, bundle_dir=str(bundle.parent), eval_checkpoint=6000
    )
    tr = TaskRun(cfg, "wipe")
    saved = tr.base_dir("base_vt") / "checkpoints"
    for step in ["006000", "006250"]:
        (saved / step / "pretrained_model").mkdir(parents=True)
    (saved / "last").symlink_to("006250")
    cmd = tr.eval_command("vital_vt", "orange", tmp_path / "out")
    assert f"--policy.base_policy_path={saved / '006000' / 'pretrained_model'}" in cmd
    assert tr.eval_dir("vital_vt", "orange") == tmp_path / "wipe" / "eval_006000" / "vital_vt" / "orange"
    assert f"--policy.path={bundle}" in tr.eval_command(
        "vital", "orange", tmp_path / "out"
    )  # the bundle's own
    cfg.eval_checkpoint = 0
    assert f"--policy.base_policy_path={tr.base_checkpoint('base_vt')}" in tr.eval_command(
        "vital_vt", "orange", tmp_path / "out"
    )
    assert tr.eval_dir("vital_vt", "orange") == tmp_path / "wipe" / "eval" / "vital_vt" / "orange"
    cfg.eval_checkpoint = 5000
    with pytest.raises(FileNotFoundError, match=r"eval_checkpoint=5000.*saved steps: \[6000, 6250\]"):
        tr.eval_command("base_vt", "orange", tmp_path / "out")
    with pytest.raises(ValueError, match="eval_checkpoint"):
        ExperimentConfig(eval_checkpoint=-1)


def test_parallel_stage_commands_all_run_and_the_first_failure_is_raised(tmp_path):
    import sys

    tr = TaskRun(ExperimentConfig(root=str(tmp_path), tasks=["wipe"]), "wipe")
    code = "import os, sys, pathlib; pathlib.Path(sys.argv[1]).write_text(os.environ['OMP_NUM_THREADS'])"
    jobs = [([sys.executable, "-c", code, str(tmp_path / f"job{i}")], f"job{i}.log") for i in range(3)]
    jobs.insert(1, ([sys.executable, "-c", "raise SystemExit(3)"], "bad.log"))
    with pytest.raises(RuntimeError, match="stage command failed \\(3\\)"):
        tr.run_parallel(jobs, workers=2)
    assert all((tmp_path / f"job{i}").read_text().isdigit() for i in range(3))
    assert (tmp_path / "wipe" / "logs" / "bad.log").is_file()


def test_rollout_checkpoints_are_spaced_or_named_and_resume_extends_the_schedule(tmp_path, monkeypatch):
    def task_run(**kw):
        return TaskRun(ExperimentConfig(root=str(tmp_path), tasks=["wipe"], base_steps=2000, **kw), "wipe")

    ckpts = task_run().base_dir() / "checkpoints"
    for step in (250, 500, 750, 1000):
        (ckpts / f"{step:06d}" / "pretrained_model").mkdir(parents=True)
        (ckpts / f"{step:06d}" / "pretrained_model" / "train_config.json").write_text("{}")
    (ckpts / "last").symlink_to(ckpts / "001000")
    assert [p.name for p in task_run(rollout_checkpoints=2).checkpoints()] == ["000250", "001000"]
    named = task_run(rollout_steps=[500, 750])
    assert [p.name for p in named.checkpoints()] == ["000500", "000750"]
    assert [p.name for p in named.rollout_roots()] == ["step_000500", "step_000750"]
    with pytest.raises(FileNotFoundError, match=r"rollout_steps \[300\] have no checkpoint"):
        task_run(rollout_steps=[300]).checkpoints()

    calls = []
    tr = task_run()
    monkeypatch.setattr(tr, "run", lambda cmd, log: calls.append(cmd))
    tr.stage_base()  # 1000 of 2000 steps done: resume the last checkpoint with the longer schedule
    assert "--resume=true" in calls[0] and "--steps=2000" in calls[0]
    assert calls[0][1] == f"--config_path={ckpts / 'last' / 'pretrained_model' / 'train_config.json'}"


def _latent_run(tmp_path, **overrides) -> TaskRun:
    """A wiping run on a bundle, 2 validation and 3 training candidate episodes, evaluated with the head."""
    cfg = ExperimentConfig(
        root=str(tmp_path),
        tasks=["wipe"],
        use_bundle=True,
        bundle_dir=str(tmp_path / "b"),
        candidate_episodes=3,
        candidate_val_episodes=2,
        eval_verifier="latent",
        **overrides,
    )
    return TaskRun(cfg, "wipe")


def test_candidate_and_latent_verifier_stages_and_evaluating_with_the_latent_verifier(tmp_path, monkeypatch):
    tr = _latent_run(tmp_path)
    calls = []
    monkeypatch.setattr(tr, "run", lambda cmd, log: calls.append(cmd))
    tr.stage_candidates()
    val, train = calls
    assert f"--policy_path={tmp_path / 'b' / 'wipe'}" in val
    assert "--seed=300010" in val and "--num_episodes=2" in val
    assert f"--output_dir={tr.candidate_dir('val')}" in val
    assert "--seed=300012" in train and "--num_episodes=3" in train  # after the validation seeds
    for split, episodes in (("val", 2), ("train", 3)):  # recorded: nothing to do
        for i in range(episodes):
            tr.candidate_dir(split).mkdir(parents=True, exist_ok=True)
            (tr.candidate_dir(split) / f"seed_{300000 + i}.npz").write_bytes(b"")
    tr.stage_candidates()
    assert len(calls) == 2
    tr.stage_latent_verifier()
    latent = calls[-1]
    assert latent[0].endswith("lerobot-vital-train-latent-verifier")
    assert f"--candidates=[{tr.candidate_dir('train')}]" in latent
    assert f"--val_candidates=[{tr.candidate_dir('val')}]" in latent
    with pytest.raises(FileNotFoundError, match="eval_verifier=latent: no latent verifier"):
        tr.eval_command("vital", "orange", tmp_path / "out")
    with pytest.raises(FileNotFoundError, match="bundle_latent: no latent verifier"):
        tr.stage_bundle_latent()
    tr.latent_verifier().mkdir(parents=True)
    (tr.latent_verifier() / "config.json").write_text('{"type": "latent_progress"}')
    (tr.latent_verifier() / "model.safetensors").write_bytes(b"head")
    tr.stage_latent_verifier()  # trained: nothing to do
    assert len(calls) == 3

    # bundle_latent: the head replaces the bundle's visual verifier, its other parts untouched
    with pytest.raises(FileNotFoundError, match="has no config.json"):
        tr.stage_bundle_latent()
    (tr.bundle() / "visual_verifier").mkdir(parents=True)
    (tr.bundle() / "config.json").write_text("{}")
    (tr.bundle() / "visual_verifier" / "config.json").write_text('{"type": "vital_progress"}')
    (tr.bundle() / "visual_verifier" / "frames.bin").write_bytes(b"old")
    tr.stage_bundle_latent()
    shipped = tr.bundle() / "visual_verifier"
    assert sorted(p.name for p in shipped.iterdir()) == ["config.json", "model.safetensors"]
    assert (shipped / "model.safetensors").read_bytes() == b"head"
    assert sorted(p.name for p in tr.bundle().iterdir()) == ["config.json", "visual_verifier"]
    from lerobot_vital.experiment.bundle import replace_part

    assert not replace_part(tr.bundle(), "visual_verifier", tr.latent_verifier())  # already there
    cmd = tr.eval_command("vital", "orange", tmp_path / "out")
    assert f"--policy.visual_verifier_path={tr.latent_verifier()}" in cmd
    assert not any("visual_verifier_path" in a for a in tr.eval_command("base", "orange", tmp_path / "out"))
    with pytest.raises(ValueError, match="eval_verifier"):
        ExperimentConfig(eval_verifier="clip")


def test_latent_verifier_stage_first_trains_the_world_model_on_the_branches_and_ships_it(
    tmp_path, monkeypatch
):
    """With branch_world_model_steps the dynamics trains on the training sets' branches (from the bundle's
    world model when the root trained none), the model replaces the bundle's, and the head comes after."""
    tr = _latent_run(tmp_path, branch_world_model_steps=50, branch_world_model_args=["--num_val_episodes=1"])
    bundle, wm = tr.bundle(), tr.branch_world_model()
    (bundle / "world_model").mkdir(parents=True)
    (bundle / "config.json").write_text("{}")
    (bundle / "world_model" / "config.json").write_text('{"from": "demonstrations"}')
    calls = []

    def run(cmd, log):
        calls.append((cmd, log))
        if cmd[0].endswith("lerobot-vital-train-world-model"):
            wm.mkdir(parents=True, exist_ok=True)
            (wm / "config.json").write_text('{"from": "branches"}')

    monkeypatch.setattr(tr, "run", run)
    tr.stage_latent_verifier()
    (train_wm, log), (latent, _) = calls
    assert log == "world_model_branches.log" and wm.parent.name == "world_model_branches"
    assert f"--init_from={bundle / 'world_model'}" in train_wm
    assert f"--branches=[{tr.candidate_dir('train')}]" in train_wm
    assert "--dynamics.steps=50" in train_wm and train_wm[-1] == "--num_val_episodes=1"
    assert (bundle / "world_model" / "config.json").read_text() == '{"from": "branches"}'
    assert latent[0].endswith("lerobot-vital-train-latent-verifier") and f"--policy_path={bundle}" in latent
    tr.stage_latent_verifier()  # the world model is trained and shipped: only the head is asked for again
    assert [c[0][0].rsplit("/", 1)[-1] for c in calls[2:]] == ["lerobot-vital-train-latent-verifier"]
    # a root that trained its own world model starts from that one, not from a bundle part replaced before
    (tr.world_model() / "config.json").parent.mkdir(parents=True)
    (tr.world_model() / "config.json").write_text("{}")
    (wm / "config.json").unlink()
    calls.clear()
    tr.stage_latent_verifier()
    assert f"--init_from={tr.world_model()}" in calls[0][0]
    assert _latent_run(tmp_path / "plain").branch_world_model() is None


def test_latent_verifier_second_round_on_the_states_vital_reaches_with_the_first_head(tmp_path, monkeypatch):
    tr = _latent_run(tmp_path, steered_candidate_episodes=4)
    calls = []
    monkeypatch.setattr(tr, "run", lambda cmd, log: calls.append((cmd, log)))

    def trained(path):
        path.mkdir(parents=True)
        (path / "config.json").write_text('{"type": "latent_progress"}')

    first, second = tr.latent_verifier(1), tr.latent_verifier(2)
    assert tr.latent_verifier() == second and first.parent.name == "latent_verifier"
    tr.stage_latent_verifier()
    (cmd, log), (record, _), (cmd2, log2) = calls  # the run only records here; the heads appear below
    assert log == "latent_verifier.log" and f"--output_dir={first.parent}" in cmd
    assert f"--candidates=[{tr.candidate_dir('train')}]" in cmd
    assert record[0].endswith("lerobot-vital-record-candidates")
    assert f"--output_dir={tr.candidate_dir('steered')}" in record
    assert "--seed=300015" in record and "--num_episodes=4" in record  # after the training seeds
    assert {"--scorer=steered", "--edit=true", f"--visual_verifier={first}"} <= set(record)
    assert log2 == "latent_verifier_2.log" and f"--output_dir={second.parent}" in cmd2
    assert f"--candidates=[{tr.candidate_dir('train')},{tr.candidate_dir('steered')}]" in cmd2
    assert f"--val_candidates=[{tr.candidate_dir('val')}]" in cmd2
    # with both heads trained and the steered episodes recorded, nothing is run again
    trained(first)
    trained(second)
    for i in range(4):
        tr.candidate_dir("steered").mkdir(parents=True, exist_ok=True)
        (tr.candidate_dir("steered") / f"seed_{300015 + i}.npz").write_bytes(b"")
    calls.clear()
    tr.stage_latent_verifier()
    assert calls == []
    assert f"--policy.visual_verifier_path={second}" in tr.eval_command("vital", "orange", tmp_path / "out")


def test_latent_verifier_third_round_steers_with_the_second_head_on_the_next_seeds(tmp_path, monkeypatch):
    tr = _latent_run(tmp_path, steered_candidate_episodes=4, latent_rounds=3)
    calls = []
    monkeypatch.setattr(tr, "run", lambda cmd, log: calls.append((cmd, log)))
    (tr.latent_verifier(2).parent / "imagined").mkdir(parents=True)  # what the second round imagined
    tr.stage_latent_verifier()
    assert [log for _, log in calls] == [
        "latent_verifier.log",
        "candidates_steered.log",
        "latent_verifier_2.log",
        "candidates_steered_2.log",
        "latent_verifier_3.log",
    ]
    (record2, _), (record3, _), (cmd3, _) = calls[1], calls[3], calls[4]
    assert "--seed=300015" in record2 and "--seed=300019" in record3  # each round on seeds of its own
    assert f"--output_dir={tr.candidate_dir('steered_2')}" in record3
    assert f"--visual_verifier={tr.latent_verifier(2)}" in record3
    steered = f"{tr.candidate_dir('steered')},{tr.candidate_dir('steered_2')}"
    assert f"--candidates=[{tr.candidate_dir('train')},{steered}]" in cmd3
    assert f"--output_dir={tr.latent_verifier(3).parent}" in cmd3
    # the third round starts from the second's imagined latents; the second found none of the first's
    assert f"--imagined_from=[{tr.latent_verifier(2).parent}]" in cmd3
    assert not any(a.startswith("--imagined_from") for a in calls[2][0])
    assert tr.latent_verifier() == tr.latent_verifier(3)
    tr.latent_verifier(3).mkdir(parents=True)
    (tr.latent_verifier(3) / "config.json").write_text('{"type": "latent_progress"}')
    assert f"--policy.visual_verifier_path={tr.latent_verifier(3)}" in tr.eval_command(
        "vital", "orange", tmp_path
    )
    # without steered episodes there is one round, whatever latent_rounds says
    assert _latent_run(tmp_path, latent_rounds=3).latent_verifier() == tr.latent_verifier(1)
    with pytest.raises(ValueError, match="latent_rounds"):
        ExperimentConfig(latent_rounds=0)


def _dataset(root: Path, episodes: int) -> None:
    (root / "meta").mkdir(parents=True, exist_ok=True)
    (root / "meta" / "info.json").write_text(json.dumps({"total_episodes": episodes}))


def _wipe_run(tmp_path, **fields) -> TaskRun:
    """The wiping task of an experiment under ``tmp_path`` with its bundle in ``tmp_path / "b"``."""
    cfg = ExperimentConfig(root=str(tmp_path), tasks=["wipe"], bundle_dir=str(tmp_path / "b"), **fields)
    return TaskRun(cfg, "wipe")


def test_tactile_head_stage_trains_on_rollouts_of_the_bundle_and_ships_the_head(tmp_path, monkeypatch):
    import lerobot_vital.experiment.datasets as datasets

    assert TaskRun(ExperimentConfig(root=str(tmp_path), tasks=["wipe"]), "wipe").tactile_head() is None
    tr = _wipe_run(
        tmp_path, tactile_rollouts=4, tactile_steered_rollouts=2, verifier_args=["--num_val_episodes=2"]
    )
    with pytest.raises(FileNotFoundError, match="tactile_head: no steered-policy bundle"):
        tr.stage_tactile_head()
    bundle = tr.bundle()
    (bundle / "tactile_verifier").mkdir(parents=True)
    (bundle / "config.json").write_text("{}")
    (bundle / "tactile_verifier" / "config.json").write_text('{"type": "tactile_alignment", "old": true}')
    _dataset(tr.demos, 5)
    records, merges, calls = [], [], []

    def record(root, episodes, seed, policy=None):
        records.append((root, episodes, seed, policy))
        _dataset(root, episodes)

    def merge(sources, target, repo_id):
        merges.append(list(sources))
        _dataset(target, 11)

    def run(cmd, log):
        calls.append((cmd, log))
        head = tr.tactile_head()
        head.mkdir(parents=True)
        (head / "config.json").write_text('{"type": "tactile_alignment", "old": false}')

    monkeypatch.setattr(tr, "record", record)
    monkeypatch.setattr(tr, "run", run)
    monkeypatch.setattr(datasets, "merge_datasets", merge)
    tr.stage_tactile_head()
    base_rollouts, steered_rollouts = tr.dir / "tactile_rollouts", tr.dir / "tactile_rollouts_steered"
    assert records == [
        (base_rollouts, 4, 500000, bundle / "base_policy"),
        (steered_rollouts, 2, 510000, bundle),
    ]
    assert merges == [[tr.demos, base_rollouts, steered_rollouts]]
    ((cmd, log),) = calls
    assert cmd[0].endswith("lerobot-vital-train-verifiers") and log == "verifiers_tactile.log"
    assert {f"--dataset_root={tr.dir / 'tactile_data'}", f"--world_model={bundle / 'world_model'}"} <= set(
        cmd
    )
    assert {
        "--progress.enabled=false",
        "--num_val_episodes=2",
        f"--output_dir={tr.dir / 'verifiers_tactile'}",
    } <= set(cmd)
    assert json.loads((bundle / "tactile_verifier" / "config.json").read_text())["old"] is False
    tr.stage_tactile_head()  # recorded, merged, trained and shipped: nothing to do
    assert len(calls) == 1 and len(merges) == 1
    # the trained models' evaluation steers with the new head; the base policy needs none
    last = [a for a in tr.eval_command("vital", "orange", tmp_path / "o") if "tactile_verifier_path" in a][-1]
    assert last == f"--policy.tactile_verifier_path={tr.tactile_head()}"
    assert not any("tactile_verifier_path" in a for a in tr.eval_command("base", "orange", tmp_path / "o"))
    shutil.rmtree(tr.tactile_head())
    with pytest.raises(FileNotFoundError, match="no tactile head"):
        tr.eval_command("vital", "orange", tmp_path / "o")


def test_tactile_head_stage_can_train_a_tactile_world_model_and_ships_it_beside_the_head(
    tmp_path, monkeypatch
):
    import lerobot_vital.experiment.datasets as datasets

    tr = _wipe_run(
        tmp_path,
        tactile_rollouts=3,
        tactile_world_model_steps=40,
        tactile_world_model_args=["--num_val_episodes=1"],
    )
    bundle, wm = tr.bundle(), tr.tactile_world_model()
    assert wm == tr.dir / "tactile_world_model" / "pretrained_model"
    (bundle / "tactile_verifier").mkdir(parents=True)
    (bundle / "config.json").write_text('{"type": "vital_steered", "tactile_world_model_path": null}')
    (bundle / "tactile_verifier" / "config.json").write_text("{}")
    _dataset(tr.demos, 5)
    calls = []

    def run(cmd, log):
        calls.append((cmd, log))
        out = wm if "world-model" in cmd[0] else tr.tactile_head()
        out.mkdir(parents=True)
        (out / "config.json").write_text(json.dumps({"trained_by": log}))

    monkeypatch.setattr(tr, "record", lambda root, episodes, seed, policy=None: _dataset(root, episodes))
    monkeypatch.setattr(tr, "run", run)
    monkeypatch.setattr(datasets, "merge_datasets", lambda sources, target, repo_id: _dataset(target, 8))
    tr.stage_tactile_head()
    (wm_cmd, wm_log), (head_cmd, _) = calls
    assert wm_cmd[0].endswith("lerobot-vital-train-world-model") and wm_log == "tactile_world_model.log"
    assert {
        f"--dataset_root={tr.dir / 'tactile_data'}",
        f"--init_from={bundle / 'world_model'}",
        "--dynamics.steps=40",
        f"--output_dir={wm.parent}",
        "--num_val_episodes=1",
    } <= set(wm_cmd)
    assert f"--world_model={wm}" in head_cmd  # the head learns on the new model's predictions
    assert json.loads((bundle / "tactile_world_model" / "config.json").read_text()) == {
        "trained_by": "tactile_world_model.log"
    }
    assert (
        json.loads((bundle / "config.json").read_text())["tactile_world_model_path"] == "tactile_world_model"
    )
    tr.stage_tactile_head()  # trained and shipped: nothing to do
    assert len(calls) == 2
    assert f"--policy.tactile_world_model_path={wm}" in tr.eval_command("vital", "orange", tmp_path / "o")
    shutil.rmtree(wm)
    with pytest.raises(FileNotFoundError, match="no tactile world model"):
        tr.eval_command("vital", "orange", tmp_path / "o")


def _eval(folder, outcomes):
    """An evaluation folder of ``vital``: outcomes[(goal, seed)] = (success, erased)."""
    (folder / "vital").mkdir(parents=True)
    for goal in ("orange", "black"):
        lines = [
            json.dumps({"goal": goal, "seed": seed, "is_success": ok, "erased": erased})
            for (g, seed), (ok, erased) in outcomes.items()
            if g == goal
        ]
        (folder / "vital" / f"{goal}.episodes.jsonl").write_text("\n".join(lines) + "\n")
    return folder


def test_paired_differences_of_two_evaluations_pair_episodes_by_goal_and_seed(tmp_path):
    base = _eval(tmp_path / "a", {("orange", 1): (0, 0.2), ("orange", 2): (0, 0.4), ("black", 1): (1, 1.0)})
    new = _eval(tmp_path / "b", {("black", 1): (1, 1.0), ("orange", 2): (1, 1.0), ("orange", 1): (0, 0.5)})
    d = paired_differences(eval_episodes(base, "vital"), eval_episodes(new, "vital"))
    assert d["n"] == 3 and "progress" not in d  # only what every episode has
    # erased: differences +30, +60, 0 (paired by goal and seed, not by line)
    assert d["erased"]["base"] == pytest.approx(160 / 3) and d["erased"]["new"] == pytest.approx(250 / 3)
    assert d["erased"]["diff"] == pytest.approx(30.0) and d["erased"]["diff_se"] == pytest.approx(30 / 3**0.5)
    assert d["is_success"]["diff"] == pytest.approx(100 / 3)
    other = _eval(tmp_path / "c", {("orange", 1): (0, 0.2), ("orange", 3): (0, 0.4), ("black", 1): (1, 1.0)})
    with pytest.raises(ValueError, match="different episodes"):
        paired_differences(eval_episodes(base, "vital"), eval_episodes(other, "vital"))
    with pytest.raises(FileNotFoundError, match="base"):
        eval_episodes(base, "base")
