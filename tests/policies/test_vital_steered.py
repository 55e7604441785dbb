import json
import subprocess
import sys

import numpy as np
import pytest
import torch
from toys import (
    FRONT,
    GEL,
    IMAGE_SIZE,
    STATE_DIM,
    WRIST,
    ToyLatentVerifier,
    ToyTactileVerifier,
    ToyVisualVerifier,
    ToyWorldModel,
)

from lerobot_vital import VitalSteeredConfig, VitalSteeredPolicy
from lerobot_vital.steering.phases import load_phase_plans

PLAN = "configs/phase_plans/pipette.yaml"
TASK = "transfer the liquid to the yellow cup and return"


def _batch(b=1, seed=0):
    g = torch.Generator().manual_seed(seed)
    img = lambda: torch.randn(b, 3, IMAGE_SIZE, IMAGE_SIZE, generator=g)  # noqa: E731 - normalised images
    return {
        FRONT: img(),
        WRIST: img(),
        GEL: torch.rand(b, 3, IMAGE_SIZE, IMAGE_SIZE, generator=g),  # raw (not a base-policy input)
        "observation.state": torch.rand(b, STATE_DIM, generator=g) * 2 - 1,
        "task": [TASK] * b,
    }


def _policy(base_dir, mode="vital", **kw):
    components = {
        "world_model": kw.pop("world_model", ToyWorldModel()),
        "visual_verifier": kw.pop("visual_verifier", ToyVisualVerifier()),
        "tactile_verifier": kw.pop("tactile_verifier", ToyTactileVerifier()),
        "tactile_world_model": kw.pop("tactile_world_model", None),
    }
    kw.setdefault("phase_plan_path", PLAN)
    cfg = VitalSteeredConfig(base_policy_path=str(base_dir), mode=mode, device="cpu", push_to_hub=False, **kw)
    return VitalSteeredPolicy(cfg, **components)


def _count_samples(policy) -> list[int]:
    """The batch size of every call the policy makes to its base policy's sampler, from now on."""
    seen = []
    original = policy.base.diffusion.conditional_sample

    def counting(batch_size, **kw):
        seen.append(batch_size)
        return original(batch_size, **kw)

    policy.base.diffusion.conditional_sample = counting
    return seen


def test_plugin_discovery_through_lerobot_loader():
    code = (
        "from lerobot.utils.import_utils import register_third_party_plugins;"
        "register_third_party_plugins();"
        "from lerobot.configs.policies import PreTrainedConfig;"
        "from lerobot.policies.factory import get_policy_class;"
        "assert 'vital_steered' in PreTrainedConfig.get_known_choices();"
        "print(get_policy_class('vital_steered').__name__)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip().endswith("VitalSteeredPolicy")


def test_base_mode_reproduces_base_chunk(tiny_policy_dir):
    policy = _policy(tiny_policy_dir, mode="base")
    batch = _batch(b=2)
    noise = torch.randn(2, 16, 7, generator=torch.Generator().manual_seed(3))
    ours = policy.predict_action_chunk(batch, noise=noise)
    base_batch = {k: batch[k] for k in (FRONT, WRIST)}
    base_batch["observation.state"] = batch["observation.state"].unsqueeze(1)  # (B, n_obs_steps, S)
    theirs = policy.base.predict_action_chunk(base_batch, noise=noise)
    assert torch.allclose(ours, theirs, atol=1e-6)


@pytest.mark.parametrize("horizon, calls", [(8, 1), (16, 2)])
def test_candidates_come_from_one_batched_call_per_chunk(tiny_policy_dir, horizon, calls):
    policy = _policy(tiny_policy_dir, mode="visual_lookahead", num_candidates=5, lookahead_horizon=horizon)
    seen = _count_samples(policy)
    policy.predict_action_chunk(_batch(b=2))
    assert seen == [10] * calls  # B * N samples per call
    assert policy.visual_verifier.calls == [5, 5]  # N candidates of each env scored in one call


def test_visual_lookahead_picks_argmax(tiny_policy_dir):
    policy = _policy(tiny_policy_dir, mode="visual_lookahead", num_candidates=6, lookahead_horizon=16)
    policy.predict_action_chunk(_batch())
    rec = policy.trace[-1]
    assert rec["chosen"] == max(range(6), key=lambda i: rec["visual_scores"][i])
    assert rec["visual_reward"] == pytest.approx(max(rec["visual_scores"]))


def test_naive_fusion_picks_argmax_of_normalised_sum(tiny_policy_dir):
    policy = _policy(tiny_policy_dir, mode="naive_fusion", num_candidates=6)
    policy.predict_action_chunk(_batch())
    rec = policy.trace[-1]
    v, t = torch.tensor(rec["visual_scores"]), torch.tensor(rec["tactile_rewards"])
    norm = lambda x: (x - x.min()) / (x.max() - x.min()).clamp_min(1e-8)  # noqa: E731
    assert rec["chosen"] == int((norm(v) + norm(t)).argmax())


def test_uninformative_visual_scores_leave_the_choice_to_the_base_or_to_touch(tiny_policy_dir):
    free = _policy(tiny_policy_dir, mode="naive_fusion", num_candidates=6)
    free.predict_action_chunk(_batch())
    rec = free.trace[-1]
    v, t = torch.tensor(rec["visual_scores"]), torch.tensor(rec["tactile_rewards"])
    spread = float(v.max() - v.min())
    assert rec["visual_informative"] is True and spread > 0
    # a threshold above the spread: fusion ranks by touch alone, lookahead keeps the first sample
    gated = _policy(tiny_policy_dir, mode="naive_fusion", num_candidates=6, min_visual_spread=spread * 1.01)
    gated.predict_action_chunk(_batch())
    assert gated.trace[-1]["visual_informative"] is False
    assert gated.trace[-1]["chosen"] == int(t.argmax())
    look = _policy(
        tiny_policy_dir, mode="visual_lookahead", num_candidates=6, min_visual_spread=spread * 1.01
    )
    plain = look.predict_action_chunk(_batch())
    assert look.trace[-1]["chosen"] == 0
    # ViTaL executes that plain base chunk too: no selected mode, nothing to refine
    vital = _policy(tiny_policy_dir, mode="vital", num_candidates=6, min_visual_spread=spread * 1.01)
    assert torch.equal(vital.predict_action_chunk(_batch()), plain)
    assert vital.trace[-1]["edit_rewards"] == []  # no edit ran at all
    edited = _policy(tiny_policy_dir, mode="vital", num_candidates=6).predict_action_chunk(_batch())
    assert not torch.equal(edited, plain)
    # below the spread nothing changes
    kept = _policy(tiny_policy_dir, mode="naive_fusion", num_candidates=6, min_visual_spread=spread * 0.99)
    kept.predict_action_chunk(_batch())
    assert kept.trace[-1]["chosen"] == rec["chosen"] and kept.trace[-1]["visual_informative"] is True
    with pytest.raises(ValueError, match="min_visual_spread"):
        VitalSteeredConfig(mode="vital", min_visual_spread=-0.1)


def test_vital_k0_equals_visual_anchor(tiny_policy_dir):
    anchor = _policy(tiny_policy_dir, mode="visual_lookahead", num_candidates=4).predict_action_chunk(
        _batch()
    )
    k0 = _policy(tiny_policy_dir, mode="vital", num_candidates=4, edit_steps=0)
    edited = k0.predict_action_chunk(_batch())
    assert torch.equal(anchor, edited)
    assert k0.trace[-1]["edit_shift"] == [0.0] * edited.shape[-1]


def test_vital_guidance_raises_tactile_reward_over_sdedit(tiny_policy_dir):
    """Same seed, lambda 10 vs 0: the first guided step sees the same x0; the last one must score higher."""
    plain = _policy(tiny_policy_dir, mode="vital", num_candidates=4, guidance_scale=0.0)
    plain.predict_action_chunk(_batch())
    guided = _policy(tiny_policy_dir, mode="vital", num_candidates=4, guidance_scale=10.0)
    with torch.inference_mode():  # as lerobot-eval calls it
        guided.predict_action_chunk(_batch())
    rewards = guided.trace[-1]["edit_rewards"]
    assert len(rewards) == 4 and rewards[-1] > rewards[0]
    assert plain.trace[-1]["edit_rewards"] == []  # lambda 0 takes no gradient at all
    assert plain.trace[-1]["chosen"] == guided.trace[-1]["chosen"]
    # the editing strength is traced per action dimension; guidance moves the chunk further than SDEdit
    shift, sdedit = (torch.tensor(p.trace[-1]["edit_shift"]) for p in (guided, plain))
    assert shift.shape == (7,) and sdedit.shape == (7,) and bool((sdedit > 0).any())
    assert float(shift.sum()) > float(sdedit.sum())


def test_tactile_guidance_and_sampling_run(tiny_policy_dir):
    for mode in ("tactile_guidance", "tactile_sampling"):
        policy = _policy(tiny_policy_dir, mode=mode, num_candidates=4)
        actions = policy.predict_action_chunk(_batch())
        assert actions.shape == (1, 8, 7) and torch.isfinite(actions).all()
    rec = policy.trace[-1]
    assert rec["chosen"] == max(range(4), key=lambda i: rec["tactile_rewards"][i])


def test_tactile_guidance_steps(tiny_policy_dir):
    """guidance_steps guides only the last K DDIM steps: K gradient evaluations, and with lambda 0 the
    same chunk as the unguided base policy on the same noise."""
    steps = {}
    for k in (0, 4):
        policy = _policy(tiny_policy_dir, mode="tactile_guidance", guidance_steps=k)
        policy.predict_action_chunk(_batch())
        steps[k] = len(policy.trace[-1]["edit_rewards"])
    assert steps == {0: policy.sampler.num_inference_steps, 4: 4}
    unguided = _policy(tiny_policy_dir, mode="tactile_guidance", guidance_steps=4, guidance_scale=0.0)
    base = _policy(tiny_policy_dir, mode="base")
    assert torch.allclose(
        unguided.predict_action_chunk(_batch()), base.predict_action_chunk(_batch()), atol=1e-5
    )
    with pytest.raises(ValueError, match="guidance_steps"):
        _policy(tiny_policy_dir, mode="tactile_guidance", guidance_steps=99)
    with pytest.raises(ValueError, match="policy.guidance_steps"):
        VitalSteeredConfig(base_policy_path=str(tiny_policy_dir), guidance_steps=-1)


def test_seeded_determinism_and_reset(tiny_policy_dir):
    def episodes(policy):
        out = []
        for _ in range(2):
            policy.reset()  # as lerobot-eval does before every episode
            out.append([policy.select_action(_batch(seed=s)) for s in range(9)])
        return out

    policy = _policy(tiny_policy_dir, num_candidates=3)
    first, second = episodes(policy)
    assert len(policy.trace) == 4  # two chunks of 8 per episode
    # a new episode draws new noise (same observations, different chunk) ...
    assert not torch.equal(first[0], second[0])
    # ... and the whole run is reproducible
    again = episodes(_policy(tiny_policy_dir, num_candidates=3))
    assert all(torch.equal(a, b) for a, b in zip(first + second, again[0] + again[1], strict=True))


def test_execute_steps_runs_the_first_actions_of_each_steered_chunk_then_steers_again(tiny_policy_dir):
    policy = _policy(tiny_policy_dir, num_candidates=3, execute_steps=3)
    policy.visual_verifier.score = lambda frames, text: torch.zeros(frames.shape[0])  # no phase switch
    chunks = []
    steer = policy.predict_action_chunk

    def keep(batch, noise=None):
        chunks.append(steer(batch, noise=noise))
        return chunks[-1]

    policy.predict_action_chunk = keep
    actions = [policy.select_action(_batch(seed=s)) for s in range(9)]
    assert len(chunks) == 3 and chunks[0].shape[1] == 8  # whole chunks are steered, 3 actions of each run
    assert all(torch.equal(actions[3 * i + t], chunks[i][:, t]) for i in range(3) for t in range(3))
    assert [r["step"] for r in policy.trace] == [0, 3, 6]
    assert policy._trackers[0].steps_in_phase == 9  # the phase's clock counts executed steps
    with pytest.raises(ValueError, match="policy.execute_steps=9 is larger"):
        _policy(tiny_policy_dir, execute_steps=9)
    with pytest.raises(ValueError, match="policy.execute_steps must be >= 1"):
        _policy(tiny_policy_dir, execute_steps=0)


def test_visuo_tactile_base_and_two_obs_steps(tmp_path, tiny_policy_dir_2obs):
    from toys import make_tiny_diffusion_policy

    vt_dir = make_tiny_diffusion_policy(tmp_path / "vt", cameras=(FRONT, WRIST, GEL))
    for base in (vt_dir, tiny_policy_dir_2obs):
        policy = _policy(base, num_candidates=3)
        for s in range(9):
            action = policy.select_action(_batch(seed=s))
        assert action.shape == (1, 7)
        # The world model sees raw images: the base preprocessor's normalisation (mean 0.5, std 0.25 in the
        # tiny policies) is undone, for the tactile image too when the base policy consumes it.
        seen = policy.world_model.last_observation
        batch = _batch(seed=8)
        assert torch.allclose(seen[FRONT], batch[FRONT] * 0.25 + 0.5, atol=1e-5)
        expected_gel = batch[GEL] * 0.25 + 0.5 if base == vt_dir else batch[GEL]
        assert torch.allclose(seen[GEL], expected_gel, atol=1e-5)


def test_phase_switch_and_timing_in_trace(tiny_policy_dir, tmp_path):
    trace = tmp_path / "trace.jsonl"
    policy = _policy(tiny_policy_dir, num_candidates=3, phase_threshold=0.0, trace_path=str(trace))
    plan = load_phase_plans(PLAN)[TASK]
    plan_first = plan.phases[0].visual_threshold
    assert plan_first == 0.7
    vv = policy.visual_verifier
    vv.score = lambda frames, text: torch.ones(frames.shape[0])  # every imagined frame passes
    for s in range(8 * 7):
        policy.select_action(_batch(seed=s))
    records = [json.loads(line) for line in trace.read_text().splitlines()]
    assert [r["phase"] for r in records] == [0, 1, 1, 1, 1, 1, 2]
    assert [r["tactile_text"] for r in records][:2] == ["grasp lightly", "grasp heavily"]
    assert all(r["timing_ms"]["total"] > 0 for r in records)
    assert set(records[0]["timing_ms"]) >= {
        "sampling",
        "interleaving",
        "visual_verification",
        "tactile_verification",
        "total",
    }
    policy.reset()
    assert policy._trackers is None


@pytest.mark.parametrize("switch_on", ["imagined", "observed"])
def test_phase_switch_reads_the_imagined_or_the_real_frame(tiny_policy_dir, switch_on):
    policy = _policy(tiny_policy_dir, num_candidates=3, phase_switch_on=switch_on)
    # The imagined goal is reached (the 3 candidates score 1); the real frame (scored alone) is not.
    policy.visual_verifier.score = lambda frames, text: torch.full(
        (frames.shape[0],), float(frames.shape[0] > 1)
    )
    for s in range(8 * 3):
        policy.select_action(_batch(seed=s))
    records = policy.trace
    assert all(r["visual_reward"] == 1.0 for r in records)
    if switch_on == "imagined":
        assert [r["phase"] for r in records] == [0, 1, 1]
        assert all(r["observed_visual_reward"] is None for r in records)
    else:
        assert [r["phase"] for r in records] == [0, 0, 0]
        assert all(r["observed_visual_reward"] == 0.0 for r in records)


def test_save_load_round_trip(tiny_policy_dir, tmp_path):
    policy = _policy(tiny_policy_dir, mode="base", num_candidates=2)
    policy.save_pretrained(tmp_path / "steered")
    loaded = VitalSteeredPolicy.from_pretrained(tmp_path / "steered")
    assert loaded.config.mode == "base"
    assert (tmp_path / "steered" / "policy_preprocessor.json").is_file()
    batch, noise = _batch(), torch.randn(1, 16, 7)
    assert torch.allclose(
        policy.predict_action_chunk(batch, noise), loaded.predict_action_chunk(batch, noise)
    )
    assert loaded.plans == policy.plans


def test_bad_input_errors(tiny_policy_dir, tmp_path):
    with pytest.raises(ValueError, match="base_policy_path is required"):
        VitalSteeredPolicy(VitalSteeredConfig(mode="base", device="cpu"))
    with pytest.raises(ValueError, match="policy.mode='best'"):
        VitalSteeredConfig(mode="best")
    with pytest.raises(ValueError, match="num_candidates"):
        VitalSteeredConfig(num_candidates=0)
    with pytest.raises(ValueError, match="policy.phase_switch_on='later'"):
        VitalSteeredConfig(phase_switch_on="later")
    with pytest.raises(ValueError, match="edit_steps=9 is larger"):
        _policy(tiny_policy_dir, edit_steps=9)
    with pytest.raises(ValueError, match="action_dim=6"):
        _policy(tiny_policy_dir, world_model=ToyWorldModel(action_dim=6))
    with pytest.raises(ValueError, match="block_size=4"):
        _policy(tiny_policy_dir, world_model=ToyWorldModel(block_size=4))
    with pytest.raises(ValueError, match="tactile stream"):
        _policy(tiny_policy_dir, world_model=ToyWorldModel(tactile=False))
    with pytest.raises(ValueError, match="visual_verifier_path"):
        _policy(tiny_policy_dir, mode="visual_lookahead", visual_verifier=None)
    bad_plan = tmp_path / "plan.yaml"
    bad_plan.write_text("instruction: x\nphases: []\n")
    with pytest.raises(ValueError, match="non-empty"):
        _policy(tiny_policy_dir, phase_plan_path=str(bad_plan))
    act_dir = tmp_path / "act"
    act_dir.mkdir()
    (act_dir / "config.json").write_text(json.dumps({"type": "act"}))
    with pytest.raises(ValueError, match="is a 'act' policy"):
        VitalSteeredPolicy(VitalSteeredConfig(base_policy_path=str(act_dir), mode="base", device="cpu"))
    policy = _policy(tiny_policy_dir, num_candidates=2)
    with pytest.raises(KeyError, match="known instructions"):
        policy.predict_action_chunk({**_batch(), "task": ["dance"]})


@pytest.mark.parametrize("lookahead_noise", ["independent", "shared"])
def test_shared_lookahead_noise_leaves_only_the_first_chunks_to_tell_candidates_apart(
    tiny_policy_dir, lookahead_noise
):
    """Candidates with the same first chunk imagine the same future when their later chunks share their
    noise draw, and different ones when each draws its own; the amount drawn is the same either way."""
    policy = _policy(
        tiny_policy_dir, mode="visual_lookahead", num_candidates=4, lookahead_noise=lookahead_noise
    )
    one = torch.randn(1, 16, 7, generator=torch.Generator().manual_seed(5))
    noise = one.repeat(8, 1, 1)  # two envs, four identical candidates each
    policy.predict_action_chunk(_batch(b=2), noise=noise)
    result = policy.last_steering["result"]
    front = result.imagined[FRONT].unflatten(0, (2, 4))
    same = [torch.allclose(front[b, 0], front[b, i], atol=1e-6) for b in range(2) for i in range(1, 4)]
    assert all(same) if lookahead_noise == "shared" else not any(same)
    assert not torch.allclose(front[0, 0], front[1, 0])  # the two envs still draw apart
    after = torch.rand(1, generator=policy.generator)
    other = _policy(tiny_policy_dir, mode="visual_lookahead", num_candidates=4)
    other.predict_action_chunk(_batch(b=2), noise=noise)
    torch.testing.assert_close(torch.rand(1, generator=other.generator), after)


def test_lookahead_noise_is_checked_by_name(tiny_policy_dir):
    with pytest.raises(ValueError, match="policy.lookahead_noise='common'"):
        _policy(tiny_policy_dir, mode="visual_lookahead", lookahead_noise="common")
    with pytest.raises(ValueError, match="policy.lookahead_actions='own'"):
        _policy(tiny_policy_dir, mode="visual_lookahead", lookahead_actions="own")


@pytest.mark.parametrize("horizon, calls", [(16, 1), (24, 2)])
def test_planned_lookahead_rolls_out_each_candidates_own_horizon(tiny_policy_dir, horizon, calls):
    """With ``planned`` later chunks the 16-step lookahead imagines the world model stepped through each
    candidate's whole sampled horizon, samples the policy once, and draws the same noise as ``requery``;
    a chunk past the sampled horizon queries the policy again."""
    policy = _policy(
        tiny_policy_dir,
        mode="visual_lookahead",
        num_candidates=3,
        lookahead_horizon=horizon,
        lookahead_actions="planned",
    )
    seen = _count_samples(policy)
    batch = _batch(b=2)
    policy.predict_action_chunk(batch)
    assert seen == [6] * calls
    result = policy.last_steering["result"]
    wm, raw = policy.world_model, policy.codec.unnormalize_action(result.candidates)  # (6, 16, A)
    z = {k: v.repeat_interleave(3, dim=0) for k, v in wm.encode(wm.last_observation).items()}
    if horizon == 16:
        expected = wm.step(wm.step(z, raw[:, :8]), raw[:, 8:])
        for key in expected:
            torch.testing.assert_close(result.imagined[key], expected[key])
    after = torch.rand(1, generator=policy.generator)
    other = _policy(tiny_policy_dir, mode="visual_lookahead", num_candidates=3, lookahead_horizon=horizon)
    other.predict_action_chunk(batch)
    torch.testing.assert_close(other.last_steering["result"].candidates, result.candidates)
    torch.testing.assert_close(torch.rand(1, generator=other.generator), after)


def test_lookahead_draws_score_each_candidate_by_the_mean_over_its_later_chunks(tiny_policy_dir):
    """Each candidate's second chunk is drawn three times; its visual score is the mean of its three
    imagined futures' scores, and with planned second chunks (no draw) it is the single future's."""
    policy = _policy(tiny_policy_dir, mode="visual_lookahead", num_candidates=4, lookahead_draws=3)
    seen = []
    score = policy.visual_verifier.score

    def recording(frames, text):
        seen.append(score(frames, text))
        return seen[-1]

    policy.visual_verifier.score = recording
    noise = torch.randn(8, 16, 7, generator=torch.Generator().manual_seed(2))
    policy.predict_action_chunk(_batch(b=2), noise=noise)
    result = policy.last_steering["result"]
    assert [s.shape[0] for s in seen] == [12, 12]  # N * draws per env, one call each
    expected = torch.stack([s.view(4, 3).mean(-1) for s in seen]).float()
    torch.testing.assert_close(result.visual_scores, expected)
    assert not all(torch.allclose(s.view(4, 3)[:, 0], s.view(4, 3)[:, 1]) for s in seen)  # draws differ
    assert result.imagined[FRONT].shape[0] == 8  # the first draws, one row per candidate

    planned = {
        m: _policy(
            tiny_policy_dir,
            mode="visual_lookahead",
            num_candidates=4,
            lookahead_draws=m,
            lookahead_actions="planned",
        )
        for m in (1, 3)
    }
    for p in planned.values():
        p.predict_action_chunk(_batch(b=2), noise=noise)
    one, three = (planned[m].last_steering["result"].visual_scores for m in (1, 3))
    torch.testing.assert_close(three, one)

    shared = _policy(
        tiny_policy_dir,
        mode="visual_lookahead",
        num_candidates=4,
        lookahead_draws=3,
        lookahead_noise="shared",
    )
    shared.predict_action_chunk(_batch(b=2), noise=noise[:1].repeat(8, 1, 1))  # identical candidates
    scores = shared.last_steering["result"].visual_scores
    torch.testing.assert_close(scores, scores[:, :1].expand(-1, 4))  # their three draws are shared
    with pytest.raises(ValueError, match="lookahead_draws must be >= 1"):
        VitalSteeredConfig(lookahead_draws=0)


def test_lookahead_again_imagines_stored_candidates_as_the_steerer_did(tiny_policy_dir):
    """From a candidate set's stored observation and executed chunks, and the generator the steering step's
    later chunks drew from, the policy imagines each candidate's draws again as it did when it steered."""
    from lerobot_vital.experiment.diagnostics import lookahead_again
    from lerobot_vital.verifiers.candidates import Branches, CandidateSets, frames_uint8, observation_arrays

    policy = _policy(tiny_policy_dir, mode="visual_lookahead", num_candidates=3, lookahead_draws=2)
    g = torch.Generator().manual_seed(4)
    pixels = lambda: torch.randint(0, 256, (1, 3, IMAGE_SIZE, IMAGE_SIZE), generator=g) / 255.0  # noqa: E731
    raw = {FRONT: pixels(), WRIST: pixels()}
    batch = {
        **policy.codec.normalize(raw),
        GEL: pixels(),
        "observation.state": torch.rand(1, STATE_DIM, generator=g) * 2 - 1,
        "task": [TASK],
    }
    state = policy.generator.get_state()
    policy.predict_action_chunk(batch)
    result, wm = policy.last_steering["result"], policy.world_model
    start = {
        k: v[None] for k, v in observation_arrays(wm.last_observation, sorted(wm.last_observation)).items()
    }
    after = {k: v[:, None].repeat(3, axis=1) for k, v in start.items()}
    actions = policy.codec.unnormalize_action(result.candidates)[None].numpy()
    branches = Branches(start, after, after, actions, np.ones((1, 3), bool))
    zeros = np.zeros(1, np.int64)
    sets = CandidateSets(
        {FRONT: after[FRONT]}, np.zeros((1, 3), np.float32), ["x"], zeros, zeros, {}, branches
    )

    generator = torch.Generator()
    generator.set_state(state)
    policy.sampler.randn(3, generator, "cpu", torch.float32)  # the candidates' own noise
    looked = lookahead_again(sets, policy, generator, cameras=[FRONT]).pop(FRONT).astype(int)
    assert looked.shape == (1, 3, 2, 3, IMAGE_SIZE, IMAGE_SIZE)
    steered = frames_uint8(wm.decode(result.imagined, keys=[FRONT])[FRONT]).astype(int)
    assert np.abs(looked[0, :, 0] - steered).max() <= 1  # the first draws (the stored frames' rounding)
    assert np.abs(looked[0, :, 1] - steered).max() > 1  # the second draws are others
    planned = _policy(tiny_policy_dir, mode="visual_lookahead", num_candidates=3, lookahead_actions="planned")
    with pytest.raises(ValueError, match="lookahead_actions='requery'"):
        lookahead_again(sets, planned)


def test_a_latent_verifier_scores_the_imagined_lookahead_without_decoding_it(tiny_policy_dir):
    """A verifier that reads latents gets every chunk's imagined latents of the candidates (a first chunk's
    rows repeated for each draw of the later ones), no frame is decoded for it, and ViTaL picks its argmax;
    a real observation is scored through the world model's encoder."""
    verifier = ToyLatentVerifier()
    policy = _policy(
        tiny_policy_dir, mode="vital", visual_verifier=verifier, num_candidates=4, lookahead_draws=2
    )
    decoded = []
    decode = policy.world_model.decode
    policy.world_model.decode = lambda z, keys=None: decoded.append(keys) or decode(z, keys)
    noise = torch.randn(8, 16, 7, generator=torch.Generator().manual_seed(3))
    policy.predict_action_chunk(_batch(b=2), noise=noise)
    result = policy.last_steering["result"]
    assert [k for k in decoded if k == [policy.config.verifier_camera]] == []  # only the policy's inputs
    assert len(verifier.calls) == 2  # one call per env, with all its candidates' draws
    first, final = verifier.calls[0]
    assert first[FRONT].shape[0] == final["observation.state"].shape[0] == 8  # 4 candidates x 2 draws
    torch.testing.assert_close(first[FRONT][0], first[FRONT][1])  # the first chunk is the same for both draws
    expected = torch.sigmoid(first[FRONT].mean(dim=(1, 2)) + final["observation.state"].sum(-1))
    torch.testing.assert_close(result.visual_scores[0], expected.view(4, 2).mean(-1).float())
    assert result.chosen[0] == int(result.visual_scores[0].argmax())

    observed = _policy(
        tiny_policy_dir, mode="tactile_sampling", visual_verifier=ToyLatentVerifier(), num_candidates=2
    )
    observed.predict_action_chunk(_batch(b=1))
    latents = observed.world_model.encode(observed.last_steering["raw_observation"])
    want = float(torch.sigmoid(latents[FRONT].mean() + latents["observation.state"].sum()))
    calls = observed.visual_verifier.calls
    assert len(calls) == 1 and len(calls[0]) == 2  # the real observation, as a lookahead that stays put
    assert observed.trace[-1]["observed_visual_reward"] == pytest.approx(want)


def test_a_latent_verifier_must_read_what_the_world_model_predicts(tiny_policy_dir):
    class Elsewhere(ToyLatentVerifier):
        latent_keys = ["observation.images.side"]

    with pytest.raises(ValueError, match="observation.images.side.*does not predict"):
        _policy(tiny_policy_dir, mode="vital", visual_verifier=Elsewhere())
    with pytest.raises(ValueError, match="reads 2 chunks of the lookahead"):
        _policy(tiny_policy_dir, mode="vital", visual_verifier=ToyLatentVerifier(), lookahead_horizon=8)


def _other_dynamics() -> ToyWorldModel:
    """A toy world model with the same encoder and other dynamics (like one trained on with --init_from)."""
    wm = ToyWorldModel()
    with torch.no_grad():
        wm.effect.copy_(0.05 * torch.randn(wm.effect.shape, generator=torch.Generator().manual_seed(7)))
    return wm


def test_a_tactile_world_model_drives_the_tactile_stage_and_leaves_the_lookahead_alone(tiny_policy_dir):
    """With policy.tactile_world_model_path the tactile rewards and the edit read that model's one-block
    prediction, while the visual lookahead is still the world model's."""
    noise = torch.randn(4, 16, 7, generator=torch.Generator().manual_seed(5))
    scored = {}
    for name, wm, twm in (("plain", ToyWorldModel(), None), ("split", ToyWorldModel(), _other_dynamics())):
        policy = _policy(
            tiny_policy_dir, mode="vital", num_candidates=4, world_model=wm, tactile_world_model=twm
        )
        policy.predict_action_chunk(_batch(), noise=noise)
        scored[name] = policy.trace[-1]
        if twm is not None:
            assert twm.encode_calls == 1 and policy.steerer.tactile_world_model is twm
    plain, split = scored["plain"], scored["split"]
    assert split["visual_scores"] == plain["visual_scores"] and split["chosen"] == plain["chosen"]
    assert split["edit_rewards"] != plain["edit_rewards"]

    # tactile sampling ranks by the tactile world model's prediction: what the policy with it as its only
    # world model scores on the same candidates
    twm, idle = _other_dynamics(), ToyWorldModel()
    split = _policy(
        tiny_policy_dir, mode="tactile_sampling", num_candidates=4, world_model=idle, tactile_world_model=twm
    )
    alone = _policy(tiny_policy_dir, mode="tactile_sampling", num_candidates=4, world_model=_other_dynamics())
    plain = _policy(tiny_policy_dir, mode="tactile_sampling", num_candidates=4)
    rewards = []
    for policy in (split, alone, plain):
        policy.predict_action_chunk(_batch(), noise=noise)
        rewards.append(torch.tensor(policy.trace[-1]["tactile_rewards"]))
    torch.testing.assert_close(rewards[0], rewards[1])
    assert not torch.allclose(rewards[0], rewards[2])
    assert idle.encode_calls == 0  # no lookahead: the world model is not run at all

    with pytest.raises(ValueError, match="tactile_world_model_path.*must match"):
        _policy(tiny_policy_dir, tactile_world_model=ToyWorldModel(block_size=4))


def _history() -> dict:
    """One normalised observation as a (B, n_obs_steps, ...) history."""
    batch = _batch()
    return {k: batch[k][:, None] for k in (FRONT, WRIST, "observation.state")}


def test_sampling_eta_spreads_candidates_from_one_noise_draw(tiny_policy_dir):
    from lerobot_vital.steering.sampling import DiffusionSampler

    base = _policy(tiny_policy_dir, mode="base").base
    cond = DiffusionSampler(base).global_cond(_history()).repeat(4, 1)
    noise = torch.randn(1, 16, 7, generator=torch.Generator().manual_seed(1)).repeat(4, 1, 1)
    lerobots = DiffusionSampler(base).sample(cond, noise)
    # eta -> 0 is LeRobot's own DDIM sampler, step for step
    nearly = DiffusionSampler(base, eta=1e-6).sample(cond, noise, torch.Generator().manual_seed(2))
    assert torch.allclose(nearly, lerobots, atol=1e-4)
    assert torch.equal(lerobots[0], lerobots[3])  # same conditioning and noise: the same chunk
    stochastic = DiffusionSampler(base, eta=1.0)
    spread = stochastic.sample(cond, noise, torch.Generator().manual_seed(2))
    assert (spread[0] - spread[3]).abs().max() > 1e-3  # fresh noise at every update tells them apart
    again = stochastic.sample(cond, noise, torch.Generator().manual_seed(2))
    assert torch.equal(spread, again)  # drawn from the steering generator: reproducible
    with pytest.raises(ValueError, match="eta"):
        DiffusionSampler(base, eta=-0.5)


def test_noise_scale_widens_the_initial_noise_of_the_steering_steps_chunks_only(tiny_policy_dir):
    noises = {}
    for mode in ("base", "vital"):
        for scale in (1.0, 2.0):
            policy = _policy(tiny_policy_dir, mode=mode, num_candidates=3, noise_scale=scale)
            calls, sample = [], policy.sampler.sample

            def recorded(cond, noise, generator=None, calls=calls, sample=sample):
                calls.append(noise.clone())
                return sample(cond, noise, generator)

            policy.sampler.sample = recorded
            policy.predict_action_chunk(_batch())
            noises[mode, scale] = calls
    # the same seeded draw, scaled: the base mode's chunk and ViTaL's candidates
    assert torch.allclose(noises["base", 2.0][0], 2 * noises["base", 1.0][0])
    assert noises["vital", 1.0][0].shape[0] == 3
    assert torch.allclose(noises["vital", 2.0][0], 2 * noises["vital", 1.0][0])
    # the lookahead's later chunk is the base policy's own continuation: standard normal noise
    assert len(noises["vital", 2.0]) == 2
    assert torch.allclose(noises["vital", 2.0][1], noises["vital", 1.0][1])
    with pytest.raises(ValueError, match="policy.noise_scale"):
        VitalSteeredConfig(base_policy_path=str(tiny_policy_dir), noise_scale=0.0, push_to_hub=False)


def test_sampling_eta_runs_seeded_in_every_sampling_mode(tiny_policy_dir):
    for mode in ("base", "visual_lookahead", "vital"):
        chunks = [
            _policy(tiny_policy_dir, mode=mode, num_candidates=3, sampling_eta=1.0).predict_action_chunk(
                _batch()
            )
            for _ in range(2)
        ]
        assert torch.equal(*chunks), mode  # the per-update noise comes from the seeded steering generator
        plain = _policy(tiny_policy_dir, mode=mode, num_candidates=3).predict_action_chunk(_batch())
        assert not torch.allclose(plain, chunks[0], atol=1e-4), mode  # and it changes what is sampled
    with pytest.raises(ValueError, match="policy.sampling_eta"):
        VitalSteeredConfig(base_policy_path=str(tiny_policy_dir), sampling_eta=1.5, push_to_hub=False)
