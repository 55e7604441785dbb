"""End to end: ``lerobot-eval --policy.type=vital_steered`` on the simulated benchmark, and ``--policy.path``."""

import dataclasses
import json
import logging
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from lerobot_vital.world_model import (
    DecoderConfig,
    DynamicsConfig,
    EncoderConfig,
    VitalWorldModel,
    VitalWorldModelConfig,
)

SIZE = 32
PLAN = Path(__file__).parents[2] / "configs" / "phase_plans" / "wipe.yaml"


@pytest.fixture(scope="module")
def components(tmp_path_factory):
    """Tiny random-weight base policy, world model and verifiers of the real classes, saved to disk."""
    from toys import FRONT, WRIST, make_tiny_diffusion_policy

    from lerobot_vital.verifiers import (
        TactileAlignmentConfig,
        TactileAlignmentVerifier,
        VitalProgressConfig,
        VitalProgressRewardModel,
    )

    root = tmp_path_factory.mktemp("e2e")
    import toys

    toys.IMAGE_SIZE = SIZE
    base = make_tiny_diffusion_policy(root / "base", cameras=(FRONT, WRIST))
    enc = dict(
        type="trainable", image_size=SIZE, channels=16, num_downsamples=2, num_res_blocks=1, embed_dim=16
    )
    dec = dict(channels=16, num_res_blocks=1, res_channels=8, upsample_factors=[2, 2])
    wm = VitalWorldModel(
        VitalWorldModelConfig(
            image_size=SIZE,
            rgb_encoder=EncoderConfig(**enc),
            tactile_encoder=EncoderConfig(**enc),
            dynamics=DynamicsConfig(
                proj_dim=16,
                action_hidden_dim=16,
                action_emb_dim=8,
                depth=1,
                num_heads=2,
                head_dim=8,
                mlp_dim=32,
                dropout=0.0,
            ),
            rgb_decoder=DecoderConfig(**dec),
            tactile_decoder=DecoderConfig(**dec),
        )
    )
    wm.save_pretrained(root / "wm")
    VitalProgressRewardModel(VitalProgressConfig(image_size=SIZE, channels=(8, 16))).save_pretrained(
        root / "visual"
    )
    TactileAlignmentVerifier(
        TactileAlignmentConfig(latent_dim=16, hidden_dim=16, num_layers=1)
    ).save_pretrained(root / "tactile")
    torch.manual_seed(0)
    return root, base


def _eval(args, out: Path):
    cmd = [
        str(Path(sys.executable).parent / "lerobot-eval"),
        *args,
        "--env.type=vital_sim",
        "--env.task=wipe",
        "--env.goal=orange",
        f"--env.image_size={SIZE}",
        "--env.episode_length=16",
        "--eval.n_episodes=1",
        "--eval.batch_size=1",
        "--seed=7",
        f"--output_dir={out}",
    ]
    proc = subprocess.run(
        cmd,
        capture_output=True,
        text=True,
        timeout=900,
        env={**__import__("os").environ, "HF_HUB_OFFLINE": "1", "MUJOCO_GL": "egl"},
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return json.loads((out / "eval_info.json").read_text())


@pytest.mark.slow
def test_lerobot_eval_vital_steered_and_saved_policy(components, tmp_path):
    root, base = components
    trace = tmp_path / "trace.jsonl"
    info = _eval(
        [
            "--policy.type=vital_steered",
            f"--policy.base_policy_path={base}",
            f"--policy.world_model_path={root / 'wm'}",
            f"--policy.visual_verifier_path={root / 'visual'}",
            f"--policy.tactile_verifier_path={root / 'tactile'}",
            f"--policy.phase_plan_path={PLAN}",
            "--policy.num_candidates=3",
            f"--policy.trace_path={trace}",
            "--policy.device=cpu",
        ],
        tmp_path / "eval",
    )
    assert info["overall"]["n_episodes"] == 1
    records = [json.loads(line) for line in trace.read_text().splitlines()]
    assert len(records) == 2  # 16 steps = 2 steered chunks of 8
    assert (
        records[0]["visual_text"] == "wipe the orange marks"
        and records[0]["tactile_text"] == "wipe the board"
    )
    assert len(records[0]["visual_scores"]) == 3 and len(records[0]["edit_rewards"]) == 4

    # Bundle everything (float16 storage) and evaluate it again through --policy.path, another mode.
    from lerobot_vital.experiment.bundle import write_bundle

    bundle = write_bundle(tmp_path / "bundle", num_candidates=3, **_parts(components))
    trace2 = tmp_path / "trace2.jsonl"
    info = _eval(
        [f"--policy.path={bundle}", "--policy.mode=visual_lookahead", f"--policy.trace_path={trace2}"],
        tmp_path / "eval_saved",
    )
    assert info["overall"]["n_episodes"] == 1
    records = [json.loads(line) for line in trace2.read_text().splitlines()]
    assert records[0]["mode"] == "visual_lookahead" and len(records[0]["visual_scores"]) == 3


def _parts(components) -> dict:
    root, base = components
    return dict(
        base_policy_path=base,
        world_model_path=root / "wm",
        visual_verifier_path=root / "visual",
        tactile_verifier_path=root / "tactile",
        phase_plan_path=PLAN,
    )


def test_bundle_stores_float16_and_loads_the_same_policy(components, tmp_path):
    from safetensors.torch import load_file

    from lerobot_vital import VitalSteeredPolicy
    from lerobot_vital.experiment.bundle import write_bundle

    bundle = write_bundle(tmp_path / "bundle", num_candidates=2, **_parts(components))
    files = sorted(bundle.rglob("model.safetensors"))
    assert len(files) == 4  # base, world model, two verifiers
    for f in files:
        assert all(t.dtype == torch.float16 for t in load_file(f).values() if t.is_floating_point()), f
    for f in set(bundle.rglob("*.safetensors")) - set(files):  # processor statistics keep their precision
        assert all(t.dtype == torch.float32 for t in load_file(f).values() if t.is_floating_point()), f
    loaded = VitalSteeredPolicy.from_pretrained(bundle)
    assert loaded.config.mode == "vital" and loaded.config.num_candidates == 2
    # the diagnostics load it by directory too, with the base policy's camera size
    from lerobot_vital.experiment.diagnostics import load_policy_dir

    assert load_policy_dir(str(bundle))[3] == SIZE
    assert Path(loaded.config.phase_plan_path).read_text() == PLAN.read_text()
    # The modules stay float32; their values are the float16-rounded originals.
    from lerobot.policies.diffusion.modeling_diffusion import DiffusionPolicy

    original = DiffusionPolicy.from_pretrained(components[1]).state_dict()
    for key, value in loaded.base.state_dict().items():
        assert value.dtype == original[key].dtype
        if value.is_floating_point():
            assert torch.equal(value, original[key].half().float()), key
    # Rewriting replaces the bundle whole; a missing part is refused by name and leaves it intact.
    write_bundle(bundle, dtype="float32", num_candidates=2, **_parts(components))
    assert all(t.dtype == torch.float32 for t in load_file(files[0]).values() if t.is_floating_point())
    with pytest.raises(FileNotFoundError, match="world_model_path"):
        write_bundle(bundle, **{**_parts(components), "world_model_path": tmp_path / "nowhere"})
    assert (bundle / "config.json").is_file()


def test_bundle_drops_the_local_checkpoint_path_a_resumed_run_records(components, tmp_path):
    import shutil

    from lerobot_vital.experiment.bundle import write_bundle

    root, base = components
    resumed = tmp_path / "resumed_base"
    shutil.copytree(base, resumed)
    cfg = json.loads((resumed / "config.json").read_text())
    (resumed / "config.json").write_text(
        json.dumps({**cfg, "pretrained_path": "/somewhere/checkpoints/last"})
    )
    bundle = write_bundle(tmp_path / "bundle", **{**_parts(components), "base_policy_path": resumed})
    assert json.loads((bundle / "base_policy" / "config.json").read_text())["pretrained_path"] is None
    assert "/somewhere" not in "".join(p.read_text() for p in bundle.rglob("*.json"))


def test_steered_episode_exposes_each_steering_step_and_its_edit(components, tmp_path):
    from lerobot_vital.envs.branching import run_branch
    from lerobot_vital.envs.vital_sim_env import VitalSimEnv
    from lerobot_vital.experiment.bundle import write_bundle
    from lerobot_vital.experiment.diagnostics import (
        load_steered,
        policy_image_size,
        run_steered_episode,
        to_raw_actions,
    )

    bundle = write_bundle(tmp_path / "bundle", num_candidates=3, **_parts(components))
    policy, pre, post = load_steered(str(bundle), "vital")
    assert policy_image_size(policy) == SIZE
    env = VitalSimEnv("wipe", "orange", SIZE, episode_length=16)
    calls = []
    prefix, info = run_steered_episode(
        env, policy, pre, post, 7, "orange", lambda p, last, info: calls.append((p, last, info))
    )
    assert len(prefix) == 16 and [len(p) for p, *_ in calls] == [0, 8]  # one call per chunk of 8
    p0, last, info0 = calls[0]
    result = last["result"]
    assert result.candidates.shape[0] == 3
    assert result.anchor.shape == (1, *result.candidates.shape[1:])
    assert torch.equal(result.anchor[0], result.candidates[result.chosen[0]])
    # The executed chunk is the edited anchor, and the tactile stage alone reproduces it from the same noise.
    texts = [p.tactile for p in last["phases"]]
    args = (result.anchor, last["history"], last["raw_observation"], texts)
    same, _ = policy.steerer.edit(*args, torch.Generator().manual_seed(1))
    again, rewards = policy.steerer.edit(*args, torch.Generator().manual_seed(1))
    assert torch.equal(same, again) and len(rewards) == policy.config.edit_steps
    unchanged, none = policy.steerer.edit(*args, torch.Generator().manual_seed(1), edit_steps=0)
    assert torch.equal(unchanged, result.anchor) and none == []
    executed = to_raw_actions(post, policy.sampler.executed(result.actions))
    np.testing.assert_allclose(executed, np.stack(prefix[:8]), atol=1e-6)
    # Branching the recorded prefix replays the episode: its second chunk ends where the episode ended.
    branch = run_branch(
        VitalSimEnv("wipe", "orange", SIZE, episode_length=16), 7, "orange", prefix[:8], prefix[8:]
    )
    assert branch.infos[-1]["progress"] == info["progress"] and branch.ended
    # Each steering call is given the env's info after the last executed step (the reset's at first).
    first = run_branch(VitalSimEnv("wipe", "orange", SIZE, episode_length=16), 7, "orange", [], prefix[:8])
    keys = ("contact_state", "progress", "gel_force", "erased")
    assert info0["progress"] == 0.0
    assert [calls[1][2][k] for k in keys] == [first.infos[-1][k] for k in keys]


def test_oracle_anchors_follow_the_simulator_and_the_imagined_one_is_vital(components, tmp_path):
    from lerobot_vital.envs.vital_sim_env import VitalSimEnv
    from lerobot_vital.experiment.bundle import write_bundle
    from lerobot_vital.experiment.diagnostics import (
        OracleSteerer,
        RecordingEnv,
        load_steered,
        oracle_episode,
        run_steered_episode,
        summarise_oracle,
    )

    bundle = write_bundle(tmp_path / "bundle", num_candidates=3, **_parts(components))
    env = RecordingEnv(VitalSimEnv("wipe", "orange", SIZE, episode_length=16))
    branch_env = VitalSimEnv("wipe", "orange", SIZE, episode_length=16)
    vital, pre, post = load_steered(str(bundle), "vital")
    with pytest.raises(ValueError, match="visual_lookahead"):
        OracleSteerer(vital.steerer, "progress", True, outcome=None)
    vital_prefix, _ = run_steered_episode(env, vital, pre, post, 7, "orange")
    assert len(env.prefix) == 16

    # The world model's own anchor, then the tactile edit: exactly ViTaL's episode.
    look, pre, post = load_steered(str(bundle), "visual_lookahead")
    with pytest.raises(ValueError, match="scorer"):
        OracleSteerer(look.steerer, "best", True, outcome=None)
    episode, records = oracle_episode(env, branch_env, look, pre, post, 7, "orange", "imagined", True)
    np.testing.assert_allclose(np.stack(env.prefix), np.stack(vital_prefix), atol=1e-6)
    assert [r["step"] for r in records] == [0, 8] and "choice" not in records[0]
    # ``steered`` executes every candidate too, and still goes on with ViTaL's own anchor (a fresh policy:
    # the k-th episode of a policy draws the k-th noise)
    fresh, pre, post = load_steered(str(bundle), "visual_lookahead")
    episode, records = oracle_episode(env, branch_env, fresh, pre, post, 7, "orange", "steered", True)
    np.testing.assert_allclose(np.stack(env.prefix), np.stack(vital_prefix), atol=1e-6)
    assert all(r["choice"] == r["imagined_choice"] and len(r["outcomes"]) == 3 for r in records)

    # The simulator's choice: the best real progress (ties by the real verifier score), executed as is.
    for scorer in ("progress", "verifier"):
        episode, records = oracle_episode(env, branch_env, look, pre, post, 7, "orange", scorer, False)
        assert look.steerer.mode == "visual_lookahead" and not isinstance(look.steerer, OracleSteerer)
        for r in records:
            keys = [(o["progress"], o["real_score"]) for o in r["outcomes"]]
            keys = keys if scorer == "progress" else [k[1:] for k in keys]
            assert len(keys) == 3 and keys[r["choice"]] == max(keys)
        # from step 8 the lookahead runs to the episode's end: the chosen candidate's real outcome there is
        # the episode's own
        last = records[1]["outcomes"][records[1]["choice"]]
        assert (last["progress"], last["erased"]) == (episode["progress"], episode["erased"])
        summary = summarise_oracle([episode], records, stage_progress=0.3)
        assert summary["n"] == 1 and 0 <= summary["same_anchor"] <= 100 and summary["steps"] == 16
        assert (
            sum(part["ranked_steps"] for part in summary["stages"].values()) == summary["ranked_steps"] == 2
        )
        assert summary["verifier_pick_gap"] >= 0
        if scorer == "verifier":  # its anchors are the verifier's picks: their shortfall is theirs
            shortfall = [
                max(o["progress"] for o in r["outcomes"]) - r["outcomes"][r["choice"]]["progress"]
                for r in records
            ]
            assert summary["verifier_pick_gap"] == pytest.approx(np.mean(shortfall))
        if scorer == "progress":  # never less real progress over the lookahead than the world model's pick
            assert summary["anchor_gain"] >= 0

    # The executed candidates kept as candidate sets: their real final frames score as the oracle scored them.
    from lerobot_vital.verifiers.candidates import CandidateSets, CandidateSetWriter, score_candidates

    writer = CandidateSetWriter()
    episode, records = oracle_episode(
        env, branch_env, look, pre, post, 7, "orange", "verifier", False, candidate_sets=writer
    )
    oracle_prefix = np.stack(env.prefix)
    sets = CandidateSets.load(writer.build().save(tmp_path / "candidates.npz"))
    assert len(sets) == 2 and sets.cameras == list(look.sampler.image_keys)
    assert sets.frames[look.config.verifier_camera].shape == (2, 3, 3, SIZE, SIZE)
    assert sets.steps.tolist() == [0, 8] and sets.seeds.tolist() == [7, 7]
    assert all("frames" not in o for r in records for o in r["outcomes"])
    np.testing.assert_allclose(sets.progress, [[o["progress"] for o in r["outcomes"]] for r in records])
    scores = score_candidates(sets, look.visual_verifier.score, look.config.verifier_camera)
    np.testing.assert_allclose(scores, [[o["real_score"] for o in r["outcomes"]] for r in records], atol=1e-5)
    # and the world model's imagined final frames score as the steerer scored them when it chose
    assert sorted(sets.imagined) == sorted(sets.frames)
    camera = look.config.verifier_camera
    imagined = score_candidates(sets, look.visual_verifier.score, camera, source="imagined")
    look.steerer = recorder = _Recorder(look.steerer)
    run_steered_episode(env, look, pre, post, 7, "orange")
    look.steerer = recorder.steerer
    # (the first step's candidates are the same: later the oracle's anchors led elsewhere)
    np.testing.assert_allclose(imagined[0], recorder.results[0].visual_scores[0].numpy(), atol=2e-2)

    # Their branches: the executed actions and the real observations the world model needs to imagine them
    # again. The episode executed the anchor's first chunk, so the next step starts where its branch's first
    # chunk ended, and the episode's first actions are the anchor's.
    wm = look.world_model
    branches = sets.branches
    state = wm.state_key
    assert branches.keys == sorted([*wm.image_keys, state])
    # (the second step's lookahead ends with the 16-step episode, after its first chunk)
    assert branches.actions.shape == (2, 3, 16, 7) and branches.complete.tolist() == [[True] * 3, [False] * 3]
    np.testing.assert_array_equal(branches.actions[1, :, 8:], branches.actions[1, :, 7:8].repeat(8, axis=1))
    assert branches.end[camera].shape == (2, 3, 3, SIZE, SIZE) and branches.end[camera].dtype == np.uint8
    np.testing.assert_array_equal(branches.end[camera], sets.frames[camera])
    choice = records[0]["choice"]
    np.testing.assert_allclose(branches.actions[0, choice, :8], oracle_prefix[:8], atol=1e-6)
    np.testing.assert_allclose(branches.mid[state][0, choice], branches.start[state][1], atol=1e-6)
    np.testing.assert_array_equal(branches.mid[camera][0, choice], branches.start[camera][1])
    # any world model imagines them again from those, offline
    from lerobot_vital.experiment.diagnostics import reimagine
    from lerobot_vital.verifiers.candidates import stored_observation

    again = reimagine(sets, wm, batch_steps=1)
    assert again[camera].shape == sets.frames[camera].shape
    keys = [*wm.image_keys, state]
    z = wm.encode(stored_observation({k: branches.start[k][1:2] for k in keys}))
    actions = torch.from_numpy(branches.actions[1, 2:3])
    z = wm.step(wm.step(z, actions[:, :8]), actions[:, 8:])
    expected = (wm.decode(z, keys=[camera])[camera][0].clamp(0, 1) * 255).round().to(torch.uint8).numpy()
    np.testing.assert_array_equal(again[camera][1, 2], expected)
    # a set without branches cannot be joined to one with them, nor imagined again
    bare = CandidateSets(sets.frames, sets.progress, sets.texts, sets.seeds, sets.steps, sets.imagined)
    bare_path = bare.save(tmp_path / "bare.npz")
    with pytest.raises(ValueError, match="branch keys"):
        CandidateSets.load([tmp_path / "candidates.npz", bare_path])
    with pytest.raises(ValueError, match="without their branches"):
        reimagine(CandidateSets.load(bare_path), wm)


def test_an_oracle_episode_executing_fewer_actions_steers_again_while_its_branches_run_the_lookahead(
    components, tmp_path
):
    """With ``execute_steps`` below h the oracle's episode (and so the recorded candidate sets) steers
    every ``execute_steps`` actions, running the first of the anchor's, while each candidate's branch still
    executes the whole lookahead the world model imagines."""
    from lerobot_vital.envs.vital_sim_env import VitalSimEnv
    from lerobot_vital.experiment.bundle import write_bundle
    from lerobot_vital.experiment.diagnostics import RecordingEnv, load_steered, oracle_episode
    from lerobot_vital.verifiers.candidates import CandidateSets, CandidateSetWriter

    bundle = write_bundle(tmp_path / "bundle", num_candidates=3, **_parts(components))
    env = RecordingEnv(VitalSimEnv("wipe", "orange", SIZE, episode_length=16))
    branch_env = VitalSimEnv("wipe", "orange", SIZE, episode_length=16)
    look, pre, post = load_steered(str(bundle), "visual_lookahead", execute_steps=4)
    writer = CandidateSetWriter()
    episode, records = oracle_episode(
        env, branch_env, look, pre, post, 7, "orange", "progress", False, candidate_sets=writer
    )
    assert episode["steps"] == 16 and [r["step"] for r in records] == [0, 4, 8, 12]
    sets = CandidateSets.load(writer.build().save(tmp_path / "candidates.npz"))
    assert sets.steps.tolist() == [0, 4, 8, 12]
    branches, prefix = sets.branches, np.stack(env.prefix)
    assert branches.actions.shape == (4, 3, 16, 7)
    assert branches.complete[0].all() and not branches.complete[-1].any()  # the last ends with the episode
    for k, r in enumerate(records):  # each step ran the first 4 of its anchor's branch
        np.testing.assert_allclose(branches.actions[k, r["choice"], :4], prefix[4 * k : 4 * k + 4], atol=1e-6)


class _Recorder:
    """Wraps a steerer and keeps its results."""

    def __init__(self, steerer) -> None:
        self.steerer, self.results = steerer, []

    def __call__(self, *args, **kwargs):
        self.results.append(self.steerer(*args, **kwargs))
        return self.results[-1]


def test_record_candidates_writes_one_file_per_episode_and_resumes(components, tmp_path):
    from lerobot_vital.experiment.bundle import write_bundle
    from lerobot_vital.scripts.record_candidates import (
        RecordCandidatesConfig,
        episode_file,
        outcome_file,
        record_candidates,
        write_episode_log,
    )
    from lerobot_vital.verifiers.candidates import CandidateSets

    bundle = write_bundle(tmp_path / "bundle", num_candidates=3, **_parts(components))
    out = tmp_path / "candidates"
    cfg = RecordCandidatesConfig(
        policy_path=str(bundle), output_dir=str(out), num_episodes=2, seed=300000, episode_length=16
    )
    first = record_candidates(cfg)
    assert sorted(e["seed"] for e in first) == [300000, 300001]
    assert [e["goal"] for e in sorted(first, key=lambda e: e["seed"])] == ["orange", "black"]
    sets = CandidateSets.load(out)
    assert len(sets) == 4 and sets.seeds.tolist() == [300000, 300000, 300001, 300001]
    assert sets.progress.shape == (4, 3) and sorted(sets.imagined) == sorted(sets.frames)
    log = out / "episodes.jsonl"
    lines = [json.loads(line) for line in log.read_text().splitlines()]
    assert [e["seed"] for e in lines] == [300000, 300001]
    # an interrupted run resumes with the episodes it has not written, and logs each episode once
    episode_file(out, 300001).unlink()
    again = record_candidates(cfg)
    assert [e["seed"] for e in again] == [300001] and record_candidates(cfg) == []
    np.testing.assert_array_equal(CandidateSets.load(out).progress, sets.progress)
    assert [json.loads(line)["seed"] for line in log.read_text().splitlines()] == [300000, 300001]
    # killed between a worker's file and the log's line: the outcome beside the file restores the line
    log.write_text(json.dumps(lines[0]) + "\n")
    assert record_candidates(cfg) == []
    assert [json.loads(line) for line in log.read_text().splitlines()] == [lines[0], again[0]]
    # a file from before the outcomes were kept beside it keeps its log line
    outcome_file(out, 300000).unlink()
    assert write_episode_log(out) == [lines[0], again[0]]
    with pytest.raises(ValueError, match="scorer"):
        RecordCandidatesConfig(policy_path=str(bundle), output_dir=str(out), scorer="imagined")


def test_episode_log_is_in_numeric_seed_order(tmp_path):
    from lerobot_vital.scripts.record_candidates import episode_file, outcome_file, write_episode_log

    for seed in (10, 9, 100):
        episode_file(tmp_path, seed).write_bytes(b"")
        outcome_file(tmp_path, seed).write_text(json.dumps({"seed": seed}))
    (tmp_path / "seed_11.tmp.npz").write_bytes(b"")  # a file being written is not an episode yet
    assert [o["seed"] for o in write_episode_log(tmp_path)] == [9, 10, 100]
    assert [json.loads(line)["seed"] for line in (tmp_path / "episodes.jsonl").read_text().splitlines()] == [
        9,
        10,
        100,
    ]


def test_train_latent_verifier_on_candidate_sets_and_steer_with_it(components, tmp_path, monkeypatch, caplog):
    """The latent verifier trains on recorded candidate sets imagined as the bundle imagines them, keeps each
    file's imagination so a second run imagines nothing, and steers the bundle's policy."""
    from lerobot_vital.experiment import diagnostics
    from lerobot_vital.experiment.bundle import write_bundle
    from lerobot_vital.experiment.diagnostics import load_steered
    from lerobot_vital.scripts.record_candidates import RecordCandidatesConfig, record_candidates
    from lerobot_vital.scripts.train_latent_verifier import TrainLatentVerifierConfig, recorded_path, run
    from lerobot_vital.verifiers import LatentProgressVerifier, load_visual_verifier
    from lerobot_vital.verifiers.candidates import CandidateSets
    from lerobot_vital.world_model import load_world_model

    bundle = write_bundle(tmp_path / "bundle", num_candidates=3, **_parts(components))
    sets = tmp_path / "candidates"
    record_candidates(
        RecordCandidatesConfig(
            policy_path=str(bundle), output_dir=str(sets), num_episodes=2, seed=300000, episode_length=16
        )
    )
    cfg = TrainLatentVerifierConfig(
        policy_path=str(bundle),
        candidates=[str(sets)],
        val_candidates=[str(sets / "seed_300001.npz")],
        output_dir=str(tmp_path / "latent"),
        steps=5,
        batch_sets=2,
        hidden_dim=16,
    )
    info = run(cfg)
    assert info["sets"] == 4 and info["candidates_per_set"] == 3
    assert info["val_ranking"]["ranked_steps"] == 2
    verifier = load_visual_verifier(tmp_path / "latent" / "verifier")
    assert isinstance(verifier, LatentProgressVerifier) and verifier.num_chunks == 2
    assert verifier.latent_keys == [
        "observation.images.front",
        "observation.images.wrist",
        "observation.images.gelsight",
    ]
    cached = sorted(p.name for p in (tmp_path / "latent" / "imagined").glob("*.npz"))
    assert len(cached) == 3  # two training files, the validation file imagined with its own seed

    def imagine_nothing(*args, **kwargs):
        raise AssertionError("the kept imagination should have been used")

    first = load_visual_verifier(tmp_path / "latent" / "verifier").state_dict()
    monkeypatch.setattr(diagnostics, "lookahead_latents", imagine_nothing)
    assert run(cfg)["sets"] == 4
    # the same head, although this time nothing was imagined before it was built
    again = load_visual_verifier(tmp_path / "latent" / "verifier").state_dict()
    assert sorted(again) == sorted(first)
    for name, tensor in first.items():
        torch.testing.assert_close(again[name], tensor, msg=name)
    policy, pre, _ = load_steered(
        str(bundle), "vital", visual_verifier_path=str(tmp_path / "latent" / "verifier")
    )
    assert policy.steerer.visual_verifier.num_chunks == 2
    # the head knows the world model it learnt on (its directory recorded relative to the working
    # directory when under it): the bundle's float16 copy of it is that model, other
    # weights are refused with the field named
    assert verifier.config.world_model_fingerprint == policy.world_model.fingerprint()
    assert Path(verifier.config.world_model).resolve() == (bundle / "world_model").resolve()
    monkeypatch.chdir(tmp_path)
    assert recorded_path(bundle / "world_model") == "bundle/world_model"
    assert recorded_path("user/vital-wipe/world_model") == "user/vital-wipe/world_model"
    same, _, _ = load_steered(
        str(bundle),
        "vital",
        visual_verifier_path=str(tmp_path / "latent" / "verifier"),
        world_model_path=str(components[0] / "wm"),
    )
    assert same.world_model.fingerprint() == policy.world_model.fingerprint()
    other = load_world_model(components[0] / "wm")
    with torch.no_grad():
        next(other.dynamics.parameters()).add_(0.01)
    other.save_pretrained(tmp_path / "other_wm")
    with pytest.raises(
        ValueError, match="visual_verifier_path: the latent verifier learnt on .*another world"
    ):
        load_steered(
            str(bundle),
            "vital",
            visual_verifier_path=str(tmp_path / "latent" / "verifier"),
            world_model_path=str(tmp_path / "other_wm"),
        )
    # ViTaL with it records the candidate sets of the states it visits itself, each candidate's real
    # outcome scored by the head on the world model's encoding of its real observations
    steered = record_candidates(
        RecordCandidatesConfig(
            policy_path=str(bundle),
            output_dir=str(tmp_path / "steered"),
            num_episodes=1,
            seed=300002,
            episode_length=16,
            scorer="steered",
            edit=True,
            visual_verifier=str(tmp_path / "latent" / "verifier"),
        )
    )
    assert steered[0]["candidate_sets"] == 2 and len(CandidateSets.load(tmp_path / "steered")) == 2
    with pytest.raises(ValueError, match="--candidates"):
        TrainLatentVerifierConfig(output_dir=str(tmp_path))
    with pytest.raises(ValueError, match="--lookahead_noise"):
        TrainLatentVerifierConfig(output_dir=str(tmp_path), candidates=[str(sets)], lookahead_noise="same")

    # a head on the imagination with shared lookahead noise: imagined again (the independent draws kept
    # beside it are not reused), it records the noise, and a policy imagining otherwise is warned
    # a run in another directory starts from those latents (a later round: nothing imagined again)
    later = dataclasses.replace(
        cfg, output_dir=str(tmp_path / "later"), imagined_from=[str(tmp_path / "latent")]
    )
    assert run(later)["sets"] == 4
    with pytest.raises(FileNotFoundError, match="--imagined_from"):
        dataclasses.replace(cfg, imagined_from=[str(tmp_path / "steered")])
    monkeypatch.undo()
    shared = dataclasses.replace(
        later, output_dir=str(tmp_path / "shared"), lookahead_noise="shared", steps=1
    )
    run(shared)
    assert len(list((tmp_path / "shared" / "imagined").glob("*.npz"))) == 2 * len(cached)
    assert load_visual_verifier(tmp_path / "shared" / "verifier").config.lookahead_noise == "shared"
    assert verifier.config.lookahead_noise == "independent"
    with caplog.at_level(logging.WARNING):
        load_steered(str(bundle), "vital", visual_verifier_path=str(tmp_path / "shared" / "verifier"))
    assert "learnt on lookahead_noise='shared'" in caplog.text
    caplog.clear()
    with caplog.at_level(logging.WARNING):
        load_steered(
            str(bundle),
            "vital",
            visual_verifier_path=str(tmp_path / "shared" / "verifier"),
            lookahead_noise="shared",
        )
    assert "lookahead_noise" not in caplog.text
