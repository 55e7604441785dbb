"""Stage-by-stage diagnostics of steering on the simulated benchmark.

A steered policy runs an episode in :class:`~lerobot_vital.envs.vital_sim_env.VitalSimEnv`; at every
steering step a callback sees the executed prefix and the policy's ``last_steering`` (its inputs and the
:class:`~lerobot_vital.steering.steerer.SteeringResult`), and can branch the episode with
:mod:`lerobot_vital.envs.branching` to measure what the candidates or the edit would really have done.
The benchmarks ``bench_selection.py`` (visual mode selection) and ``bench_editing.py`` (tactile editing)
are built on this; ``bench_reach.py`` runs plain base-policy checkpoints through the same loop to see
whether they reach and grasp the object at all, ``bench_alignment.py`` measures how well aligned the
peg is when it comes down on a hole (insertion), ``bench_coverage.py`` whether the eraser presses where
the marks are (wiping), ``bench_hold.py`` where and why the dropper falls out
of the gripper (pipette), and ``bench_phase_switch.py`` where a phase plan's first visual objective is
judged reached, on the real frames and on the steered policy's imagined ones (pipette).
``bench_oracle.py`` runs whole episodes whose anchors the simulator picks instead of the world model
(:class:`OracleSteerer`): how far visual selection could take the base policy with a perfect world model.
"""

from __future__ import annotations

import itertools
import json
import math
import statistics
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from lerobot_vital.steering.interfaces import STATE_KEY, LatentVisualVerifier, image_keys_of
from lerobot_vital.steering.steerer import align_draws
from lerobot_vital.steering.timing import machine_description
from lerobot_vital.verifiers.candidates import (
    CandidateSets,
    CandidateSetWriter,
    frame_uint8,
    frames_uint8,
    observation_arrays,
    stored_observation,
)

#: on_steer(prefix (executed raw actions so far), last_steering dict of the policy, the env's info after the
#: last executed step (the reset's before the first))
SteerCallback = Callable[[list[np.ndarray], dict, dict], None]


class ExpertPolicy:
    """A scripted expert (:class:`~lerobot_vital.envs.experts.ScriptedExpert`) behind the calls these
    diagnostics make of a LeRobot policy (``reset``, ``select_action``), as a reference row; use it with
    identity pre- and postprocessors. ``action_noise`` adds Gaussian noise of that standard deviation (in
    action units, 1 = the largest step) to every translation action, from a generator seeded with ``seed``:
    how precise a policy must be for the expert's closed loop to still succeed. ``grip``, when given,
    replaces every closing gripper command (> 0) by this constant; ``grip_noise`` adds Gaussian noise of
    that standard deviation to every closing gripper command (how steady a policy's grip must be)."""

    def __init__(
        self,
        env,
        quality: str = "good",
        seed: int = 0,
        action_noise: float = 0.0,
        grip: float | None = None,
        grip_noise: float = 0.0,
    ):
        from lerobot_vital.envs.experts import ScriptedExpert

        self.expert = ScriptedExpert(env, quality, seed=seed)
        self.action_noise = action_noise
        self.grip = grip
        self.grip_noise = grip_noise
        self.rng = np.random.default_rng(seed)

    def reset(self) -> None:
        self.expert.reset()

    def select_action(self, batch) -> torch.Tensor:
        action = np.asarray(self.expert.act(), np.float32).copy()
        if self.action_noise:
            action[:3] = np.clip(action[:3] + self.action_noise * self.rng.standard_normal(3), -1.0, 1.0)
        if self.grip is not None and action[6] > 0:
            action[6] = self.grip
        if self.grip_noise and action[6] > 0:
            action[6] = np.clip(action[6] + self.grip_noise * self.rng.standard_normal(), -1.0, 1.0)
        return torch.from_numpy(action)[None]


def load_steered(policy_path: str, mode: str = "vital", **overrides):
    """(policy, preprocessor, postprocessor) of a saved vital_steered policy, on the CPU, in ``mode``."""
    from lerobot_vital.scripts.record_sim import load_policy

    policy, pre, post = load_policy(policy_path, "cpu", mode=mode, trace_path=None, **overrides)
    if getattr(policy, "name", None) != "vital_steered":
        raise ValueError(f"{policy_path}: expected a vital_steered policy, found {type(policy).__name__}")
    return policy, pre, post


def load_policy_dir(path: str, **overrides):
    """(policy, preprocessor, postprocessor, image size) of a LeRobot policy directory given as
    ``--policy_path`` (a ``lerobot-train`` checkpoint or a ``vital_steered`` policy), on the CPU, with
    ``overrides`` set in its config (e.g. ``mode="visual_lookahead"`` for a steered one); the image size is
    that of its cameras, which the simulated benchmark must render at."""
    from lerobot_vital.scripts.record_sim import load_policy

    if not (Path(path) / "config.json").is_file():
        raise FileNotFoundError(f"--policy_path {path}: no config.json (not a LeRobot policy directory)")
    policy, pre, post = load_policy(path, "cpu", **overrides)
    if getattr(policy, "name", None) == "vital_steered":
        return policy, pre, post, policy_image_size(policy)
    cameras = [k for k in policy.config.input_features if k.startswith("observation.images.")]
    return policy, pre, post, int(policy.config.input_features[cameras[0]].shape[-1])


def policy_image_size(policy) -> int:
    """Image size of the steered policy's verifier camera (the env must render at that size)."""
    return int(policy.base.config.input_features[policy.config.verifier_camera].shape[-1])


def to_raw_actions(post, chunk: torch.Tensor) -> np.ndarray:
    """(1, n, A) normalised actions -> (n, A) env actions through the policy's postprocessor."""
    return np.stack([post(chunk[:, i]).squeeze(0).cpu().numpy() for i in range(chunk.shape[1])])


def run_steered_episode(
    env,
    policy,
    pre,
    post,
    seed: int,
    goal: str,
    on_steer: SteerCallback | None = None,
    stop: Callable[[int, dict], bool] | None = None,
) -> tuple[list[np.ndarray], dict]:
    """Run one episode with ``policy``; call ``on_steer`` before the first action of every new chunk.

    ``policy`` may be any LeRobot policy (only a steered one reports steering steps). ``stop(step, info)``,
    called after every env step, ends the episode early when it returns True. Torch's generator is seeded
    with ``seed`` too, so the policy's noise draws repeat with the episode. Returns the executed raw
    actions and the final info.
    """
    from lerobot_vital.scripts.record_sim import observation_batch

    obs, info = env.reset(seed=seed, options={"goal": goal})
    policy.reset()
    torch.manual_seed(seed)
    prefix: list[np.ndarray] = []
    steered = hasattr(policy, "last_steering")
    while True:
        if steered:
            policy.last_steering = None
        with torch.inference_mode():
            action = post(policy.select_action(pre(observation_batch(obs, env.task_description))))
        if steered and policy.last_steering is not None and on_steer is not None:
            on_steer(list(prefix), policy.last_steering, info)
        action = action.squeeze(0).cpu().numpy()
        prefix.append(action)
        obs, _, terminated, truncated, info = env.step(action)
        stopped = stop is not None and stop(len(prefix) - 1, info)  # sees the last step too
        if terminated or truncated or stopped:
            return prefix, info


def lookahead_outcome(
    policy, pre, post, env, seed, goal, prefix, chunk, text, gen, cameras=(), branch_keys=()
) -> dict:
    """What one candidate really does over the lookahead, as the world model imagines it: rebuild the
    state after ``prefix``, execute ``chunk`` (1, n, A normalised), then one chunk the base policy samples
    (noise from ``gen``) on the real observations it led to. Returns the visual verifier's score of the real
    final frame under ``text`` (a latent verifier's: of the world model's encoding of the real observations
    after each chunk) and the simulator's outcome (goal progress, object held, visual success, and
    for wiping the erased share of what contact success needs); with ``cameras``, also ``frames``: each
    camera's real final frame, (3, H, W) uint8; with ``branch_keys`` (the world model's observation keys),
    also ``branch``: the executed raw actions (L, A), the observation of those keys after the first chunk
    (``mid``) and at the end (``end``), and whether the lookahead ran to its end (``complete``; else the
    actions are padded with the last one)."""
    from lerobot_vital.envs.branching import execute, replay
    from lerobot_vital.scripts.record_sim import observation_batch

    sampler, camera = policy.sampler, policy.config.verifier_camera
    _, start = replay(env, seed, goal, prefix)
    first_actions = to_raw_actions(post, chunk)
    first = execute(env, first_actions, start)
    branch, executed = first, [first_actions[: len(first.infos)]]
    if not first.ended:
        obs = first.observations[-sampler.n_obs_steps :]
        batches = [pre(observation_batch(o, env.task_description)) for o in obs]
        history = {k: torch.stack([b[k] for b in batches], dim=1) for k in sampler.input_keys}
        with torch.inference_mode():
            cond = sampler.global_cond(history)
            second = sampler.sample(cond, sampler.randn(1, gen, cond.device, cond.dtype), gen)
        second_actions = to_raw_actions(post, sampler.executed(second))
        branch = execute(env, second_actions, first.infos[-1])
        executed.append(second_actions[: len(branch.infos)])
    last_obs, info = branch.observations[-1], branch.infos[-1]
    batch = observation_batch(last_obs, env.task_description)
    verifier = policy.visual_verifier
    with torch.inference_mode():
        if isinstance(verifier, LatentVisualVerifier):  # the real observations through the world model
            ends = [first.observations, branch.observations][-verifier.num_chunks :]
            trajectory = [real_latents(policy.world_model, o, env.task_description) for o in ends]
            trajectory = [trajectory[0]] * (verifier.num_chunks - len(trajectory)) + trajectory
            score = float(verifier.score_latents(trajectory, text)[0])
        else:
            score = float(verifier.score(batch[camera], text)[0])
    out = {
        "real_score": score,
        "progress": float(info["progress"]),
        "held": float(branch.held[-1]),
        "visual_ok": float(bool(info["visual_success"])),
        "erased": float(info.get("erased", float("nan"))),
        "goal_offset": float(info.get("goal_offset", float("nan"))),
    }
    if cameras:
        out["frames"] = {k: frame_uint8(batch[k]) for k in cameras}
    if branch_keys:
        actions = np.concatenate(executed).astype(np.float32)
        length = 2 * len(first_actions)
        mid = observation_batch(first.observations[-1], env.task_description)
        out["branch"] = {
            "mid": observation_arrays(mid, branch_keys),
            "end": observation_arrays(batch, branch_keys),
            "actions": np.concatenate([actions, np.repeat(actions[-1:], length - len(actions), axis=0)]),
            "complete": len(actions) == length,
        }
    return out


def real_latents(world_model, observations: list[dict], instruction: str) -> dict[str, torch.Tensor]:
    """The world model's latents of the last of ``observations`` (env observations, oldest first), batch
    of one; a tactile window is taken from the last frames (the oldest repeated when there are too few)."""
    from lerobot_vital.scripts.record_sim import observation_batch
    from lerobot_vital.verifiers.data import tactile_window_size, to_device

    key = world_model.tactile_key
    window = 1 if key is None else tactile_window_size(world_model)
    batches = [observation_batch(o, instruction) for o in observations[-window:]]
    raw = {k: batches[-1][k] for k in (*world_model.camera_keys, STATE_KEY)}
    if key is not None:
        frames = [b[key] for b in batches]
        frames = [frames[0]] * (window - len(frames)) + frames
        raw[key] = frames[-1] if window == 1 else torch.stack(frames, dim=1)
    return world_model.encode(to_device(raw, world_model))


#: how an oracle picks the anchor among a steering step's candidates (:class:`OracleSteerer`)
ORACLE_SCORERS = ("imagined", "steered", "verifier", "progress")
#: the scorers that execute every candidate for its real outcome (what candidate sets are recorded with)
EXECUTING_SCORERS = tuple(s for s in ORACLE_SCORERS if s != "imagined")


class RecordingEnv:
    """An env that keeps the actions executed since its last reset (``prefix``), so that a steering step
    can rebuild its state on another env by a seeded reset and a replay."""

    def __init__(self, env) -> None:
        self.env, self.prefix = env, []

    def reset(self, **kwargs):
        self.prefix = []
        return self.env.reset(**kwargs)

    def step(self, action):
        self.prefix.append(np.asarray(action))
        return self.env.step(action)

    def __getattr__(self, name):
        if name == "env":
            raise AttributeError(name)
        return getattr(self.env, name)


class OracleSteerer:
    """Stands in for a steered policy's visual-lookahead :class:`~lerobot_vital.steering.steerer.Steerer`:
    the same candidates and imagined scores, the anchor picked by ``scorer``, then optionally ViTaL's edit.

    ``scorer``: ``imagined`` keeps the steerer's own choice (with ``edit`` this is ViTaL); ``steered`` keeps
    it too but still executes every candidate for its real outcome (candidate sets of the states the
    steered policy itself visits); ``verifier``
    picks the best visual-verifier score of the candidate's *real* final frame over the lookahead (a perfect
    world model); ``progress`` the best real goal progress there, ties broken by that score (a perfect world
    model and verifier). ``outcome(chunk, text)`` returns a candidate's real outcome
    (:func:`lookahead_outcome`). One env at a time; ``records`` holds one entry per steering step, and
    ``frames`` one per oracle step where the outcomes carry frames: (visual objective, camera -> the real
    final frames (N, 3, H, W) uint8, camera -> the world model's imagined ones, and where the outcomes carry
    their branches the step's :class:`~lerobot_vital.verifiers.candidates.Branches` entries, else None).
    """

    def __init__(self, steerer, scorer: str, edit: bool, outcome: Callable[..., dict]) -> None:
        if scorer not in ORACLE_SCORERS:
            raise ValueError(f"scorer={scorer!r}: expected one of {ORACLE_SCORERS}")
        if steerer.mode != "visual_lookahead":
            raise ValueError(f"OracleSteerer wraps a visual_lookahead steerer, got mode={steerer.mode!r}")
        self.steerer, self.scorer, self.edit, self.outcome = steerer, scorer, edit, outcome
        self.records: list[dict] = []
        self.frames: list[tuple[str, dict[str, np.ndarray], dict[str, np.ndarray], dict | None]] = []

    def __call__(self, history, raw_observation, visual_texts, tactile_texts, generator=None, noise=None):
        steerer = self.steerer
        result = steerer(history, raw_observation, visual_texts, tactile_texts, generator, noise)
        if len(result.chosen) != 1:
            raise ValueError(f"OracleSteerer runs one env at a time, got a batch of {len(result.chosen)}")
        record = {"imagined_choice": result.chosen[0]}
        if self.scorer != "imagined":
            n = result.candidates.shape[0]
            # each candidate's executed chunk, as the world model imagines it (not its whole horizon)
            chunks = steerer.sampler.executed(result.candidates)
            outcomes = [self.outcome(chunks[i : i + 1], visual_texts[0]) for i in range(n)]
            frames = [o.pop("frames") for o in outcomes if "frames" in o]
            branches = [o.pop("branch") for o in outcomes if "branch" in o]
            if frames:
                stacked = {k: np.stack([f[k] for f in frames]) for k in frames[0]}
                imagined = {}
                if result.imagined is not None:
                    decoded = steerer.world_model.decode(result.imagined, keys=list(stacked))
                    imagined = {k: frames_uint8(decoded[k]) for k in stacked}
                branch = None
                if branches:
                    keys = list(branches[0]["mid"])
                    branch = {
                        "start": observation_arrays(raw_observation, keys),
                        **{
                            p: {k: np.stack([b[p][k] for b in branches]) for k in keys}
                            for p in ("mid", "end")
                        },
                        "actions": np.stack([b["actions"] for b in branches]),
                        "complete": np.asarray([b["complete"] for b in branches]),
                    }
                self.frames.append((visual_texts[0], stacked, imagined, branch))
            if self.scorer == "steered":
                best = result.chosen[0]
            elif self.scorer == "progress":
                best = max(range(n), key=lambda i: (outcomes[i]["progress"], outcomes[i]["real_score"]))
            else:
                best = max(range(n), key=lambda i: outcomes[i]["real_score"])
            result.chosen, result.anchor = [best], result.candidates[best : best + 1]
            result.actions = steerer.sampler.executed(result.anchor)
            record.update(choice=best, outcomes=outcomes)
        if self.edit:
            edited, rewards = steerer.edit(result.anchor, history, raw_observation, tactile_texts, generator)
            result.apply_edit(steerer.sampler.executed(edited), rewards)
        self.records.append(record)
        return result


def load_oracle(args, episode_length: int | None = None) -> tuple:
    """What :func:`oracle_episode` runs on, from a benchmark's or a recorder's arguments (``policy_path``,
    ``task`` and the :func:`component_overrides`): (policy in visual-lookahead mode, preprocessor,
    postprocessor, a :class:`RecordingEnv` and the env candidates are executed on), the envs at the policy's
    image size."""
    from lerobot_vital.envs.vital_sim_env import VitalSimEnv

    policy, pre, post = load_steered(args.policy_path, "visual_lookahead", **component_overrides(args))
    size = policy_image_size(policy)
    env = RecordingEnv(VitalSimEnv(args.task, "random", size, episode_length=episode_length))
    branch_env = VitalSimEnv(args.task, "random", size, episode_length=episode_length)
    return policy, pre, post, env, branch_env


def oracle_episode(
    env: RecordingEnv,
    branch_env,
    policy,
    pre,
    post,
    seed: int,
    goal: str,
    scorer: str,
    edit: bool,
    candidate_sets: CandidateSetWriter | None = None,
) -> tuple[dict, list[dict]]:
    """One episode of a visual-lookahead steered policy whose anchors an :class:`OracleSteerer` picks,
    each candidate executed for real on ``branch_env``. Returns the episode's outcome and the per-step
    records (step, the world model's choice, the oracle's, every candidate's real outcome). With
    ``candidate_sets`` (and a scorer that executes the candidates), every step's candidates - their real
    and imagined final frames of the base policy's cameras, their real progress and their branches in the
    world model's observation keys - are added to it."""
    cameras = tuple(policy.sampler.image_keys) if candidate_sets is not None else ()
    wm = policy.world_model
    branch_keys = (*wm.image_keys, wm.state_key) if candidate_sets is not None else ()

    def outcome(chunk, text):
        gen = torch.Generator().manual_seed(seed * 1000 + len(env.prefix))
        return lookahead_outcome(
            policy, pre, post, branch_env, seed, goal, env.prefix, chunk, text, gen, cameras, branch_keys
        )

    steerer = policy.steerer
    oracle = policy.steerer = OracleSteerer(steerer, scorer, edit, outcome)
    steps: list[int] = []
    try:
        prefix, info = run_steered_episode(
            env, policy, pre, post, seed, goal, on_steer=lambda prefix, *_: steps.append(len(prefix))
        )
    finally:
        policy.steerer = steerer
    if candidate_sets is not None:
        oracle_steps = [(s, r) for s, r in zip(steps, oracle.records, strict=True) if "outcomes" in r]
        for (step, record), (text, frames, imagined, branch) in zip(oracle_steps, oracle.frames, strict=True):
            progress = [o["progress"] for o in record["outcomes"]]
            candidate_sets.add(frames, progress, text, seed, step, imagined, branch)
    episode = {
        "seed": seed,
        "goal": goal,
        "steps": len(prefix),
        "progress": float(info["progress"]),
        "erased": float(info.get("erased", float("nan"))),
        **{k: float(info[k]) for k in ("transferred", "spilled") if k in info},
        **{k: bool(info[k]) for k in ("is_success", "visual_success", "contact_success")},
    }
    return episode, [{"step": s, **r} for s, r in zip(steps, oracle.records, strict=True)]


def summarise_oracle(episodes: list[dict], records: list[dict], stage_progress: float | None = None) -> dict:
    """Success rates (% +- binomial s.e.), mean final progress, erased share and episode length; for an
    oracle scorer also how often its anchor is the world model's and how much more real progress over the
    lookahead it makes, and how well the verifier's scores of the real final frames rank the candidates by
    their real progress (:func:`candidate_ranking`), over all steps and, given ``stage_progress``, split by
    whether the candidates' median real progress reaches it (:func:`goal_hold_progress`); on insertion,
    the median over episodes of the closest a held candidate came to the commanded hole
    (``closest_held_offset``, m, :func:`closest_held_offsets`) and the share of episodes in which one came
    within the task's alignment tolerance (``aligned_candidate``, %)."""
    out: dict = {"n": len(episodes)}
    for key in ("is_success", "visual_success", "contact_success"):
        out[key], out[key + "_se"] = (100 * v for v in mean_se(float(e[key]) for e in episodes))
    for key in ("progress", "erased", "steps"):
        out[key], out[key + "_se"] = mean_se(e[key] for e in episodes)
    oracle = [r for r in records if "choice" in r]
    if oracle:
        progress = [[o["progress"] for o in r["outcomes"]] for r in oracle]
        out["same_anchor"] = 100 * float(np.mean([r["choice"] == r["imagined_choice"] for r in oracle]))
        out["anchor_gain"], out["anchor_gain_se"] = mean_se(
            p[r["choice"]] - p[r["imagined_choice"]] for p, r in zip(progress, oracle, strict=True)
        )
        out.update(staged_ranking(oracle, stage_progress))
        offsets = closest_held_offsets(oracle)
        if offsets:
            from lerobot_vital.envs.tasks import InsertionTask

            out["closest_held_offset"] = float(np.median(offsets))
            out["aligned_candidate"] = 100 * float(np.mean(np.less(offsets, InsertionTask.ALIGN_TOLERANCE)))
    return out


def closest_held_offsets(records: list[dict]) -> list[float]:
    """Per episode (records grouped by their ``episode``; one episode without it): the smallest
    ``goal_offset`` (m, insertion's peg from the commanded hole's centre) at which any candidate still
    holding the object ends its real lookahead, over the episode's steering steps (inf where none holds
    it). Empty where the outcomes carry no offset (the other tasks, runs recorded before it)."""
    if not records or np.isnan(records[0]["outcomes"][0].get("goal_offset", np.nan)):
        return []
    best: dict = {}
    for r in records:
        episode = r.get("episode", 0)
        best[episode] = min(
            [best.get(episode, np.inf), *(o["goal_offset"] for o in r["outcomes"] if o["held"])]
        )
    return [float(v) for v in best.values()]


def staged_ranking(records: list[dict], stage_progress: float | None = None) -> dict:
    """:func:`candidate_ranking` over all the steps and, given ``stage_progress``, under ``stages`` split by
    whether the candidates' median real progress reaches it."""
    out = candidate_ranking(records)
    if stage_progress is not None:
        reached = [
            float(np.median([o["progress"] for o in r["outcomes"]])) >= stage_progress for r in records
        ]
        out["stages"] = {
            name: candidate_ranking([r for r, x in zip(records, reached, strict=True) if x == want])
            for name, want in ((f"below {stage_progress:g}", False), (f"from {stage_progress:g}", True))
        }
    return out


def ranking_rows(ranking: dict, random_pick: bool = False) -> list[list]:
    """Table rows of a :func:`staged_ranking`, all steps then each stage: its name, steps, the candidates'
    progress spread, the rank correlation and the verifier's pick's shortfall (+- s.e.), and with
    ``random_pick`` a random pick's shortfall."""
    rows = []
    for name, part in [("all", ranking), *ranking.get("stages", {}).items()]:
        row = [
            name,
            part["ranked_steps"],
            cell(part["progress_spread"], ".3f"),
            f"{part['rho_score_progress']:+.2f} ± {part['rho_score_progress_se']:.2f}",
            f"{part['verifier_pick_gap']:.3f} ± {part['verifier_pick_gap_se']:.3f}",
        ]
        rows.append(row + [cell(part["random_pick_gap"], ".3f")] if random_pick else row)
    return rows


def goal_hold_progress(task: str) -> float | None:
    """The progress at which a task's object is held at its goal region, where the contact stage starts:
    wiping's eraser over the commanded marks, the pipette's tip over the commanded cup (None for insertion)."""
    from lerobot_vital.envs.tasks import PipetteTask, WipeTask

    if task == "wipe":
        return WipeTask.HOLD_WEIGHT + WipeTask.REACH_WEIGHT
    if task == "pipette":
        return 0.5 * PipetteTask.REACH_WEIGHT
    return None


def candidate_ranking(records: list[dict]) -> dict:
    """Over steering steps whose candidates were all executed (``outcomes``): how far their real progress
    spreads, the rank correlation of the verifier's real-frame scores with it, and how much less real
    progress the best-scored real frame makes than the best candidate (``random_pick_gap``: a random pick's)."""
    progress = [[o["progress"] for o in r["outcomes"]] for r in records]
    scores = [[o["real_score"] for o in r["outcomes"]] for r in records]
    out = {"ranked_steps": len(records)}
    out["progress_spread"], _ = mean_se(np.ptp(p) for p in progress)
    out["rho_score_progress"], out["rho_score_progress_se"] = mean_se(
        spearman(s, p) for s, p in zip(scores, progress, strict=True)
    )
    out["verifier_pick_gap"], out["verifier_pick_gap_se"] = mean_se(
        max(p) - p[int(np.argmax(s))] for s, p in zip(scores, progress, strict=True)
    )
    out["random_pick_gap"], _ = mean_se(max(p) - float(np.mean(p)) for p in progress)
    return out


def imagination_fidelity(sets: CandidateSets, camera: str) -> dict:
    """How well the world model's imagined final frames of a steering step's candidates tell them apart,
    per step and averaged (mean +- s.e.): the mean absolute pixel difference between siblings' real frames
    and between their imagined ones, the imagined frames' error against the real ones, and the correlation
    of the siblings' pairwise distances real against imagined (1: the imagination separates the candidates
    as reality does)."""
    real = sets.camera_frames(camera).astype(np.float32) / 255.0
    imagined = sets.camera_frames(camera, source="imagined").astype(np.float32) / 255.0
    s, n = real.shape[:2]
    pairs = np.triu_indices(n, 1)
    rows = {
        "real_sibling_distance": [],
        "imagined_sibling_distance": [],
        "imagined_error": [],
        "distance_corr": [],
    }
    for k in range(s):
        x, y = real[k].reshape(n, -1), imagined[k].reshape(n, -1)
        dx = np.abs(x[:, None] - x[None]).mean(-1)[pairs]
        dy = np.abs(y[:, None] - y[None]).mean(-1)[pairs]
        rows["real_sibling_distance"].append(dx.mean())
        rows["imagined_sibling_distance"].append(dy.mean())
        rows["imagined_error"].append(np.abs(x - y).mean())
        rows["distance_corr"].append(
            float(np.corrcoef(dx, dy)[0, 1]) if np.ptp(dx) and np.ptp(dy) else float("nan")
        )
    out: dict = {"steps": s}
    for key, values in rows.items():
        out[key], out[key + "_se"] = mean_se(values)
    return out


@torch.no_grad()
def reimagine(
    sets: CandidateSets, world_model, cameras: list[str] | None = None, batch_steps: int = 8
) -> dict:
    """Imagine every candidate's final frames again with ``world_model``, from the stored observation at the
    steering step and the candidate's *executed* actions (sets recorded with their branches): camera ->
    (S, N, 3, H, W) uint8. Unlike the recorded imagination, whose second chunk the policy samples on an
    imagined frame, this measures the world model alone, so any world model can be compared on the same
    candidates without the simulator."""
    branches = sets.branches
    if branches is None:
        raise ValueError("these candidate sets were recorded without their branches; record them again")
    wm = world_model
    cameras = list(sets.cameras if cameras is None else cameras)
    missing = sorted({*wm.image_keys, wm.state_key} - set(branches.keys))
    if missing:
        raise KeyError(f"the branches lack the world model's keys {missing}; they have {branches.keys}")
    length, f = branches.actions.shape[2], wm.block_size
    if length % f:
        raise ValueError(f"branches of {length} actions are not whole blocks of {f}")
    s, n = sets.progress.shape
    out = {cam: np.zeros((s, n, *sets.frames[cam].shape[2:]), np.uint8) for cam in cameras}
    keys = [*wm.image_keys, wm.state_key]
    for lo in range(0, s, batch_steps):
        hi = min(lo + batch_steps, s)
        obs = stored_observation({k: branches.start[k][lo:hi] for k in keys})
        z = {k: v.repeat_interleave(n, dim=0) for k, v in wm.encode(obs).items()}
        actions = torch.from_numpy(branches.actions[lo:hi]).float().flatten(0, 1)  # (M * N, L, A)
        for j in range(0, length, f):
            z = wm.step(z, actions[:, j : j + f])
        decoded = wm.decode(z, keys=cameras)
        for cam in cameras:
            frames = frames_uint8(decoded[cam])
            out[cam][lo:hi] = frames.reshape(hi - lo, n, *frames.shape[1:])
    return out


@torch.no_grad()
def lookahead_latents(
    sets: CandidateSets, policy, generator: torch.Generator | None = None, batch_steps: int = 4
) -> list[dict[str, np.ndarray]]:
    """Imagine every candidate's lookahead again as ``policy`` (a vital_steered policy) does when it steers
    (:meth:`~lerobot_vital.steering.steerer.Steerer.lookahead`, with its ``lookahead_horizon``,
    ``lookahead_noise`` and ``lookahead_draws``): from the stored observation at the steering step, the
    candidate's stored executed chunk, then the policy's later chunks queried on the imagined frames.
    Sets recorded with their branches; returns the imagined latents after each chunk of the lookahead,
    key -> (S, N, draws, ...) float32 each (a chunk before the draws repeated for each of them). The stored
    observation fills the policy's whole observation window."""
    branches = sets.branches
    if branches is None:
        raise ValueError("these candidate sets were recorded without their branches; record them again")
    steerer, sampler, codec, wm = policy.steerer, policy.sampler, policy.codec, policy.world_model
    if steerer.lookahead_actions != "requery":
        raise ValueError(
            "looking ahead again needs lookahead_actions='requery': the candidate sets keep each "
            "candidate's executed chunk, not its whole horizon"
        )
    keys = [*image_keys_of(wm), STATE_KEY]
    missing = sorted(({*keys, *sampler.input_keys}) - set(branches.keys))
    if missing:
        raise KeyError(f"the branches lack the policy's keys {missing}; they have {branches.keys}")
    s, n = sets.progress.shape
    if n != steerer.num_candidates:
        raise ValueError(
            f"the sets hold {n} candidates per step, the policy samples {steerer.num_candidates}"
        )
    h, start = sampler.n_action_steps, sampler.start
    num_chunks = steerer.lookahead_horizon // h
    m = steerer.num_draws(num_chunks)
    n_obs = policy.base.config.n_obs_steps
    parts: list[dict[str, list[np.ndarray]]] = [{} for _ in range(num_chunks)]
    for lo in range(0, s, batch_steps):
        hi = min(lo + batch_steps, s)
        obs = stored_observation({k: branches.start[k][lo:hi] for k in {*keys, *sampler.input_keys}})
        history = {k: v.unsqueeze(1).expand(-1, n_obs, *v.shape[1:]) for k, v in codec.normalize(obs).items()}
        history = {k: history[k] for k in sampler.input_keys}
        # each candidate's executed chunk, raw (steps * N, h, A), placed in a normalised horizon
        executed = torch.from_numpy(branches.actions[lo:hi, :, :h]).float().flatten(0, 1)
        first = torch.zeros(executed.shape[0], sampler.horizon, executed.shape[-1])
        first[:, start : start + h] = codec.normalize_action(executed)
        imagined = align_draws(steerer.lookahead(first, history, wm.encode(obs), num_chunks, generator))
        for part, latents in zip(parts, imagined, strict=True):
            for key, v in latents.items():
                part.setdefault(key, []).append(v.reshape(hi - lo, n, m, *v.shape[1:]).float().cpu().numpy())
    return [{key: np.concatenate(v) for key, v in part.items()} for part in parts]


def lookahead_again(
    sets: CandidateSets,
    policy,
    generator: torch.Generator | None = None,
    cameras: list[str] | None = None,
    batch_steps: int = 4,
) -> dict[str, np.ndarray]:
    """The final latents of :func:`lookahead_latents`, decoded: camera -> (S, N, draws, 3, H, W) uint8.
    Unlike the recorded imagination, the steering options can be changed without the simulator."""
    latents = lookahead_latents(sets, policy, generator, batch_steps)[-1]
    cameras = list(sets.cameras if cameras is None else cameras)
    lead = next(iter(latents.values())).shape[:3]
    out = {cam: np.zeros((*lead, *sets.frames[cam].shape[2:]), np.uint8) for cam in cameras}
    rows = batch_steps * lead[1] * lead[2]
    flat = {k: torch.from_numpy(v).flatten(0, 2) for k, v in latents.items()}
    with torch.no_grad():
        for lo in range(0, flat[STATE_KEY].shape[0], rows):
            decoded = policy.world_model.decode({k: v[lo : lo + rows] for k, v in flat.items()}, keys=cameras)
            for cam in cameras:
                out[cam].reshape(-1, *out[cam].shape[3:])[lo : lo + rows] = frames_uint8(decoded[cam])
    return out


def mean_se(values) -> tuple[float, float]:
    """Mean and standard error of the mean (nan where undefined)."""
    from lerobot_vital.world_model.evaluation import standard_error

    values = [float(v) for v in values if v is not None and not math.isnan(float(v))]
    if not values:
        return float("nan"), float("nan")
    return statistics.fmean(values), (standard_error(values) if len(values) > 1 else float("nan"))


def spearman(a, b) -> float:
    """Spearman rank correlation of two equal-length sequences (nan if either is constant)."""
    from scipy.stats import spearmanr

    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    if np.ptp(a) == 0 or np.ptp(b) == 0:
        return float("nan")
    return float(spearmanr(a, b).statistic)


#: steering options a branch-and-compare benchmark (or the candidate recorder) passes on to the policy as
#: they are, where given
POLICY_OPTIONS = (
    "lookahead_noise",
    "lookahead_actions",
    "lookahead_draws",
    "sampling_eta",
    "noise_scale",
    "execute_steps",
)


def component_overrides(args) -> dict:
    """Policy-config overrides from a benchmark's ``--world_model``, ``--visual_verifier`` and
    ``--tactile_verifier`` (absolute paths), ``--verifier_camera`` (the camera the visual verifier scores)
    and the :data:`POLICY_OPTIONS` (each only where given)."""
    given = {
        "world_model_path": args.world_model,
        "visual_verifier_path": args.visual_verifier,
        "tactile_verifier_path": args.tactile_verifier,
    }
    overrides = {k: str(Path(v).resolve()) for k, v in given.items() if v}
    if args.verifier_camera:
        overrides["verifier_camera"] = args.verifier_camera
    for key in POLICY_OPTIONS:
        if getattr(args, key, None) is not None:
            overrides[key] = getattr(args, key)
    return overrides


def write_results(args, seconds: float, episodes: list, summary: dict, steps: list, **fields) -> dict:
    """Write a benchmark's JSON to ``args.out`` (machine, components, task, seeds and duration first, then
    ``fields``, the episodes, the summary and the per-step rows) and say where; returns it."""
    results = {
        "machine": machine_description(args.threads),
        "policy_path": args.policy_path,
        "world_model": args.world_model,
        "visual_verifier": args.visual_verifier,
        "tactile_verifier": args.tactile_verifier,
        "verifier_camera": args.verifier_camera,
        **{key: getattr(args, key) for key in POLICY_OPTIONS},
        "task": args.task,
        "seeds": [args.seed, args.seed + args.episodes - 1],
        "seconds": seconds,
        **fields,
        "episodes": episodes,
        "summary": summary,
        "steps": steps,
    }
    return write_json(args.out, results)


def write_policy_results(args, count: int, seconds: float, policies: dict, **fields) -> dict:
    """Write the JSON of a benchmark that runs each of ``args.policy_path`` (``bench_reach.py``,
    ``bench_localisation.py``) to ``args.out``: machine, task, the ``count`` seeds from ``args.seed``,
    ``fields``, the policy directory and config overrides of each named policy row where the benchmark
    took ``--policy_name`` / ``--policy_mode``, the duration, then the per-policy results; returns it."""
    runs = getattr(args, "policy_runs", [])
    results = {
        "machine": machine_description(args.threads),
        "task": args.task,
        "seeds": [args.seed, args.seed + count - 1],
        **fields,
        **({"policy_dirs": {n: {"path": p, "overrides": o} for n, p, o in runs}} if runs else {}),
        "seconds": seconds,
        "policies": policies,
    }
    return write_json(args.out, results)


def cell(value, spec: str = ".1f") -> str:
    """A table cell: ``value`` formatted with ``spec``, or "-" where it is undefined (None)."""
    return "-" if value is None else format(value, spec)


def print_markdown_table(header: list[str], rows: list[list]) -> None:
    """Print a benchmark's table as markdown: one row per list of cells."""
    print("| " + " | ".join(header) + " |")
    print("|" + "---|" * len(header))
    for row in rows:
        print("| " + " | ".join(str(c) for c in row) + " |")


def write_json(out: str, results: dict) -> dict:
    """Write ``results`` as JSON to ``out`` (creating its folder; renamed into place, so a file rewritten
    from itself is never left half-written) and say where; returns them."""
    from lerobot_vital.world_model.cache import write_json_atomic

    Path(out).parent.mkdir(parents=True, exist_ok=True)
    write_json_atomic(Path(out), results)
    print(f"wrote {out}")
    return results


def load_seed_runs(paths: list[str]) -> list[dict]:
    """Saved benchmark runs (each with ``seeds``: [first, last]) in seed order, for merging with
    :func:`append_episodes`; their seed ranges must not overlap."""
    runs = []
    for path in paths:
        try:
            run = json.loads(Path(path).read_text())
            first, last = run["seeds"]
        except (OSError, ValueError, KeyError, TypeError) as err:
            raise ValueError(f"--from_json {path}: not a saved benchmark run with 'seeds' ({err})") from None
        runs.append((first, last, path, run))
    runs.sort(key=lambda r: r[0])
    for (_, last, path, _), (first, _, other, _) in itertools.pairwise(runs):
        if first <= last:
            raise ValueError(f"--from_json: the seeds of {path} and {other} overlap (seed {first})")
    return [run for *_, run in runs]


def append_episodes(entry: dict, episodes: list, steps: list[dict]) -> None:
    """Append one run's ``episodes`` and ``steps`` to ``entry`` (both keys), renumbering each step's
    ``episode`` after the episodes already there."""
    offset = len(entry["episodes"])
    entry["episodes"] += episodes
    entry["steps"] += [{**r, "episode": r["episode"] + offset} for r in steps]


def add_common_arguments(parser, default_out: str, episodes: int) -> None:
    """The arguments every branch-and-compare benchmark takes."""
    parser.add_argument(
        "--policy_path", default="checkpoints/vital_sim/wipe", help="a vital_steered policy dir"
    )
    parser.add_argument("--world_model", default=None, help="override the policy's world model")
    parser.add_argument("--visual_verifier", default=None, help="override the policy's visual verifier")
    parser.add_argument("--tactile_verifier", default=None, help="override the policy's tactile verifier")
    parser.add_argument(
        "--verifier_camera", default=None, help="override the camera the visual verifier scores"
    )
    parser.add_argument(
        "--lookahead_noise", default=None, help="override the policy's lookahead_noise (independent | shared)"
    )
    parser.add_argument(
        "--lookahead_actions",
        default=None,
        help="override the policy's lookahead_actions (requery | planned)",
    )
    parser.add_argument(
        "--lookahead_draws", type=int, default=None, help="override the policy's lookahead_draws"
    )
    parser.add_argument(
        "--sampling_eta", type=float, default=None, help="override the policy's sampling_eta (DDIM eta)"
    )
    parser.add_argument(
        "--noise_scale",
        type=float,
        default=None,
        help="override the policy's noise_scale (the candidates' initial noise standard deviation)",
    )
    parser.add_argument(
        "--execute_steps",
        type=int,
        default=None,
        help="override the policy's execute_steps (actions run per steering step; each candidate's branch "
        "still executes the whole lookahead)",
    )
    parser.add_argument("--task", default="wipe")
    parser.add_argument("--episodes", type=int, default=episodes, help="episodes, goals alternating")
    parser.add_argument(
        "--seed", type=int, default=200000, help="first env seed (the evaluation uses 100000+)"
    )
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    parser.add_argument("--out", default=default_out)


def add_policy_and_expert_arguments(parser, default_out: str) -> None:
    """The arguments of a benchmark that runs whole episodes of LeRobot policy directories and scripted
    experts side by side (``bench_alignment.py``, ``bench_hold.py``)."""
    parser.add_argument("--policy_path", nargs="*", default=[], help="LeRobot policy directories")
    parser.add_argument(
        "--policy_name",
        nargs="*",
        default=[],
        help="a row name per --policy_path (default: the paths)",
    )
    parser.add_argument(
        "--policy_mode",
        nargs="*",
        default=[],
        help="a steering mode per --policy_path for steered policies (saved: as saved)",
    )
    parser.add_argument("--experts", nargs="*", default=[], help="scripted-expert qualities to add")
    parser.add_argument("--episodes", type=int, default=10, help="episodes per policy, goals alternating")
    parser.add_argument("--seed", type=int, default=100000, help="first env seed")
    parser.add_argument("--image_size", type=int, default=64, help="camera size for the expert rows")
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    parser.add_argument("--out", default=default_out)


def parse_policy_and_expert_arguments(parser, task: str):
    """Parse ``parser``'s arguments (see :func:`add_policy_and_expert_arguments`) for ``task``; at least one
    policy or expert is required. Sets torch's thread count. ``args.policy_runs`` holds the
    :func:`run_policies` rows of the policy directories, named by ``--policy_name`` or their paths, each
    in its ``--policy_mode``."""
    from lerobot_vital.steering.steerer import MODES

    args = parser.parse_args()
    if not args.policy_path and not args.experts:
        parser.error("give --policy_path and/or --experts")
    for flag in ("policy_name", "policy_mode"):
        values = getattr(args, flag)
        if values and len(values) != len(args.policy_path):
            parser.error(f"--{flag}: {len(values)} values for {len(args.policy_path)} --policy_path entries")
    for mode in args.policy_mode:
        if mode != "saved" and mode not in MODES:
            parser.error(f"--policy_mode {mode!r}: not one of saved, {', '.join(MODES)}")
    names = args.policy_name or args.policy_path
    modes = args.policy_mode or ["saved"] * len(args.policy_path)
    args.policy_runs = [
        (n, p, None if m == "saved" else {"mode": m})
        for n, p, m in zip(names, args.policy_path, modes, strict=True)
    ]
    torch.set_num_threads(args.threads)
    args.task = task
    return args


def reach_episode(env, policy, pre, post, seed: int, goal: str, max_steps: int) -> dict:
    """Run ``policy`` until the object is first grasped or ``max_steps``; closest approach before that."""
    task, data = env.unwrapped.task_logic, env.unwrapped.data
    env.reset(seed=seed, options={"goal": goal})  # the episode below resets to this same state
    start = [float(v) for v in task.object_pos()[:2]]
    closest = {"xy": float("inf"), "height": float("nan"), "step": -1}

    def stop(step: int, info: dict) -> bool:
        tcp, obj = data.site("tcp").xpos, task.object_pos()
        dxy = float(np.linalg.norm(tcp[:2] - obj[:2]))
        if dxy < closest["xy"]:
            closest.update(xy=dxy, height=float(tcp[2] - obj[2]), step=step)
        return bool(task.grasped) or step + 1 >= max_steps

    prefix, _ = run_steered_episode(env, policy, pre, post, seed, goal, stop=stop)
    grasped = bool(task.grasped)
    return {
        "seed": seed,
        "goal": goal,
        "object_start_xy": start,
        "closest_xy_cm": 100 * closest["xy"],
        "height_at_closest_cm": 100 * closest["height"],
        "closest_step": closest["step"],
        "grasped": grasped,
        "grasp_step": len(prefix) - 1 if grasped else None,
    }


def run_episodes(env, policy, pre, post, episode: Callable[..., dict], count: int, seed: int) -> list[dict]:
    """``episode(env, policy, pre, post, seed, goal)`` for ``count`` seeds from ``seed``, the task's goals
    alternating; closes ``env``."""
    from lerobot_vital.envs.tasks import GOALS

    goals = GOALS[env.unwrapped.task_name]
    try:
        return [episode(env, policy, pre, post, seed + e, goals[e % 2]) for e in range(count)]
    finally:
        env.close()


def expert_runs(qualities: list[str], **variants: list) -> list[tuple[str, None, dict]]:
    """Reference rows for :func:`run_policies`: every scripted-expert quality with every combination of
    the :class:`ExpertPolicy` keyword values in ``variants`` (e.g. ``action_noise=[0, 0.1]``), each named
    ``expert:<quality>`` plus its non-default settings."""
    keys = list(variants)
    runs = []
    for quality in qualities:
        for values in itertools.product(*(variants[k] for k in keys)):
            kwargs = dict(zip(keys, values, strict=True))
            tag = "".join(f"+{k}{v:g}" for k, v in kwargs.items() if v)
            runs.append((f"expert:{quality}{tag}", None, {"quality": quality, **kwargs}))
    return runs


def run_policies(
    task: str, runs: list[tuple], episode: Callable[..., dict], count: int, seed: int, image_size: int
) -> dict[str, list[dict]]:
    """``{name: episodes}`` of :func:`run_episodes` for each ``(name, policy_dir, kwargs)`` run: a LeRobot
    policy directory (``kwargs``: None or config overrides for :func:`load_policy_dir`) or a scripted
    expert (``policy_dir`` None, ``kwargs`` those of :class:`ExpertPolicy`, rendered at ``image_size``)."""
    from lerobot_vital.envs.vital_sim_env import VitalSimEnv

    def identity(x):
        return x

    results = {}
    for name, path, kwargs in runs:
        if path is None:
            env = VitalSimEnv(task, "random", image_size)
            policy, pre, post = ExpertPolicy(env, seed=seed, **kwargs), identity, identity
        else:
            policy, pre, post, size = load_policy_dir(path, **(kwargs or {}))
            env = VitalSimEnv(task, "random", size)
        results[name] = run_episodes(env, policy, pre, post, episode, count, seed)
    return results


def _pct(n: int, of: int) -> float | None:
    """``n`` as a percentage of ``of``, or None where ``of`` is 0."""
    return 100.0 * n / of if of else None


def _median(values) -> float | None:
    """Median of the values that are not None, or None if there are none."""
    values = [v for v in values if v is not None]
    return statistics.median(values) if values else None


def _mean(values) -> float | None:
    """Mean of the values that are not None, or None if there are none."""
    values = [v for v in values if v is not None]
    return statistics.fmean(values) if values else None


def episode_steering(records: list[dict]) -> list[list[dict]]:
    """One goal's steering trace (``<goal>.trace.jsonl`` of a ``--eval.batch_size=1`` run) split into its
    episodes, in the order the episode log lists them: each episode's steering starts again at step 0."""
    episodes: list[list[dict]] = []
    for r in records:
        if r["step"] == 0 or not episodes:
            episodes.append([])
        episodes[-1].append(r)
    return episodes


def erasing_stall(episode: dict, steering: list[dict]) -> dict:
    """Where a wiping episode's erasing stopped (from its log's ``erased_trace``) and what the steering saw
    from then on: the visual score of the chosen candidate and the candidates' spread, and the tactile
    reward of the edited chunk (above 0 on the board, below it lifted)."""
    trace, every = episode["erased_trace"], episode["trace_every"]
    gains = [i for i in range(len(trace)) if trace[i] > (trace[i - 1] if i else 0.0)]
    stall = min(every * (gains[-1] + 1), episode["steps"]) if gains else 0
    after = [r for r in steering if r["step"] >= stall]
    return {
        "goal": episode.get("goal"),
        "seed": episode["seed"],
        "is_success": bool(episode["is_success"]),
        "erased": float(episode["erased"]),
        "progress": float(episode["progress"]),
        "grasped_steps": episode.get("grasped_steps"),
        "no_contact_steps": episode.get("contact_state_steps", {}).get("no_contact", 0),
        "stall_step": stall,
        "steps_after_stall": episode["steps"] - stall,
        "steering_steps_after": len(after),
        "chosen_score": _mean(r.get("visual_reward") for r in after),
        "score_spread": _mean(
            max(r["visual_scores"]) - min(r["visual_scores"]) for r in after if r.get("visual_scores")
        ),
        "tactile_reward": _mean((r.get("edit_rewards") or [None])[-1] for r in after),
    }


def summarise_stalls(rows: list[dict]) -> dict:
    """Over the failed episodes that grasped (rows of :func:`erasing_stall`): where the erasing stopped, what
    the steering saw after, and how long they spent out of contact against the completed ones."""
    failed = [r for r in rows if not r["is_success"] and r["grasped_steps"]]
    summary = {"episodes": len(rows), "failed_grasped": len(failed)}
    if failed:
        summary |= {
            "median_stall_step": statistics.median(r["stall_step"] for r in failed),
            "median_steps_after_stall": statistics.median(r["steps_after_stall"] for r in failed),
            **{
                f"mean_{k}": _mean(r[k] for r in failed)
                for k in ("erased", "progress", "chosen_score", "score_spread")
            },
            "on_board_after_stall": sum((r["tactile_reward"] or 0) > 0 for r in failed),
            "lifted_after_stall": sum((r["tactile_reward"] or 0) < 0 for r in failed),
            "median_no_contact_steps": statistics.median(r["no_contact_steps"] for r in failed),
        }
    done = [r["no_contact_steps"] for r in rows if r["is_success"]]
    if done:
        summary["median_no_contact_steps_completed"] = statistics.median(done)
    return summary


def summarise_reach(episodes: list[dict]) -> dict:
    """Grasp share and median approach; ``rho_offset_closest``: rank correlation of how far each object
    started from the episodes' mean start and how close the gripper came (near +1: the policy goes to
    where the object usually is, not where it is)."""
    grasped = [e["grasped"] for e in episodes]
    starts = np.array([e["object_start_xy"] for e in episodes])
    offsets = 100 * np.linalg.norm(starts - starts.mean(axis=0), axis=1)
    for e, offset in zip(episodes, offsets, strict=True):
        e["start_offset_cm"] = float(offset)
    return {
        "episodes": len(episodes),
        "grasped_pct": 100.0 * sum(grasped) / len(grasped),
        "rho_offset_closest": spearman(offsets, [e["closest_xy_cm"] for e in episodes]),
        "median_closest_xy_cm": statistics.median(e["closest_xy_cm"] for e in episodes),
        "median_height_at_closest_cm": statistics.median(e["height_at_closest_cm"] for e in episodes),
        "median_grasp_step": _median(e["grasp_step"] for e in episodes if e["grasped"]),
    }


def alignment_episode(env, policy, pre, post, seed: int, goal: str) -> dict:
    """Insertion: how well aligned the held peg is when it first comes down on a top hole.

    Runs a whole episode. The attempt is the first step at which the grasped peg's bottom is less than
    2 mm above the fixture top (and not below the holes' floor: on the table) within ``NEAR_RADIUS`` of a
    top hole; it records the lateral offset of the peg's axis from that hole's centre.
    ``best_hover_offset_mm`` is the smallest offset from any top hole while the grasped peg is between 2 mm
    below and 1 cm above the fixture top (how close it ever came to aligned), ``closest_to_goal_cm`` the
    smallest horizontal distance of the grasped peg from the commanded hole at any height (the carry);
    ``jammed_steps`` counts the steps jammed while the peg is grasped.
    """
    from lerobot_vital.envs import scene
    from lerobot_vital.envs.tasks import ContactState

    task = env.unwrapped.task_logic
    if task.name != "insertion":
        raise ValueError(f"alignment_episode: task {task.name!r} has no peg and holes (use insertion)")
    top = {k: v for k, v in task.holes.items() if k.startswith("top")}
    rec: dict = {
        "attempt": None,
        "best_hover": math.inf,
        "closest": math.inf,
        "jammed_steps": 0,
        "grasp_step": None,
    }

    def stop(step: int, info: dict) -> bool:
        if not task.grasped:
            return False
        if rec["grasp_step"] is None:
            rec["grasp_step"] = step
        bottom = task.peg_bottom()
        hole, offset = min(
            ((k, float(np.linalg.norm(bottom[:2] - c))) for k, c in top.items()), key=lambda x: x[1]
        )
        height = float(bottom[2] - scene.FIXTURE_HEIGHT)
        rec["closest"] = min(rec["closest"], info["goal_offset"])
        if -0.002 < height < 0.01:
            rec["best_hover"] = min(rec["best_hover"], offset)
        on_fixture = -scene.HOLE_DEPTH - 0.002 < height < 0.002
        if rec["attempt"] is None and on_fixture and offset < task.NEAR_RADIUS:
            rec["attempt"] = {"step": step, "hole": hole, "offset_mm": 1000 * offset}
        rec["jammed_steps"] += int(info["contact_state"] == ContactState.JAMMED)
        return False

    _, info = run_steered_episode(env, policy, pre, post, seed, goal, stop=stop)
    attempt = rec["attempt"]
    return {
        "seed": seed,
        "goal": goal,
        "grasp_step": rec["grasp_step"],
        "attempt_step": None if attempt is None else attempt["step"],
        "attempt_hole": None if attempt is None else attempt["hole"],
        "attempt_at_goal_hole": attempt is not None and attempt["hole"] == task.GOAL_HOLE[goal],
        "attempt_offset_mm": None if attempt is None else attempt["offset_mm"],
        "best_hover_offset_mm": None if math.isinf(rec["best_hover"]) else 1000 * rec["best_hover"],
        "closest_to_goal_cm": None if math.isinf(rec["closest"]) else 100 * rec["closest"],
        "jammed_steps": rec["jammed_steps"],
        "inserted": bool(info["contact_success"]),
        "visual_success": bool(info["visual_success"]),
    }


def summarise_alignment(episodes: list[dict]) -> dict:
    """Shares of episodes that grasped, came down on a hole (and on the commanded one), and inserted; the
    attempts' median offset and the share within the holes' clearance (0.5 mm each side) and within the
    task's ``ALIGN_TOLERANCE`` (1.5 mm, clearance plus tilt)."""
    from lerobot_vital.envs import scene
    from lerobot_vital.envs.tasks import InsertionTask

    def pct(flags) -> float:
        flags = list(flags)
        return 100.0 * sum(flags) / len(flags) if flags else float("nan")

    offsets = [e["attempt_offset_mm"] for e in episodes if e["attempt_offset_mm"] is not None]
    clearance_mm = 1000 * (scene.HOLE_HALF - scene.PEG_RADIUS)
    return {
        "episodes": len(episodes),
        "grasped_pct": pct(e["grasp_step"] is not None for e in episodes),
        "attempted_pct": pct(e["attempt_step"] is not None for e in episodes),
        "attempt_at_goal_hole_pct": pct(e["attempt_at_goal_hole"] for e in episodes),
        "median_attempt_offset_mm": _median(offsets),
        "attempts_within_clearance_pct": pct(o <= clearance_mm for o in offsets),
        "attempts_within_align_tolerance_pct": pct(
            o <= 1000 * InsertionTask.ALIGN_TOLERANCE for o in offsets
        ),
        "median_best_hover_offset_mm": _median(e["best_hover_offset_mm"] for e in episodes),
        "median_closest_to_goal_cm": _median(e["closest_to_goal_cm"] for e in episodes),
        "inserted_pct": pct(e["inserted"] for e in episodes),
        "median_jammed_steps": statistics.median(e["jammed_steps"] for e in episodes),
    }


def coverage_episode(env, policy, pre, post, seed: int, goal: str) -> dict:
    """Wiping: where the eraser pressed against where the marks are, over one whole episode.

    The wiped side is the one the eraser first touched. ``swept`` marks the board cells that were under the
    eraser while it pressed above the erase threshold at least once. Per episode: the share of that side's
    ink under the swept cells; of the ink left at the end (None when almost none is), the share never
    swept (the rest was swept too briefly or lightly) and the share inside the bounding box of the pressed
    cells (gaps between strokes; the rest lies beyond their ends); the ink's and the pressed cells'
    centroids on that side (cm, y counted away from the board's middle); how much of the ink's x extent
    (the direction the scripted expert steps its rows in) and y extent (along its strokes) the pressed
    cells miss; and the steps from the last firm press to the end with the eraser held off the board.
    For a steered policy also, at its steering steps with the eraser held above the board after a press,
    the share of its candidates whose executed chunk would bring the eraser back down to the board (their
    summed downward commands at least the gap) and how often the chosen one would (``hover``: per step).
    """
    from lerobot_vital.envs import scene
    from lerobot_vital.envs.vital_sim_env import MAX_DELTA_POS

    task = env.unwrapped.task_logic
    if task.name != "wipe":
        raise ValueError(f"coverage_episode: task {task.name!r} has no marks (use wipe)")
    rec: dict = {"swept": np.zeros(len(task.cells), bool), "last_press": None, "off_after": 0, "hover": []}

    def on_steer(prefix: list[np.ndarray], steering: dict, info: dict) -> None:
        # held above the board after having pressed: would the candidates bring the eraser back down?
        result = steering["result"]
        gap = float(task.object_pos()[2] - scene.ERASER_HALF[2] - scene.BOARD_TOP)
        if rec["last_press"] is None or not task.grasped or gap < 0.002 or result.candidates is None:
            return
        chunks = policy.sampler.executed(result.candidates)  # (N, n_action_steps, A)
        descent = [-float(to_raw_actions(post, chunks[i : i + 1])[:, 2].sum()) for i in range(len(chunks))]
        reaches = [d * MAX_DELTA_POS >= gap for d in descent]
        rec["hover"].append(
            {
                "step": len(prefix),
                "gap_cm": 100 * gap,
                "reaching": float(np.mean(reaches)),
                "chosen_reaches": bool(reaches[result.chosen[0]]),
            }
        )

    def stop(step: int, info: dict) -> bool:
        force = float(env.unwrapped.contact.pair_force["board"])
        if force > task.ERASE_THRESHOLD:
            rec["swept"][task.cells_under_eraser()] = True
            rec["last_press"], rec["off_after"] = step, 0
        elif rec["last_press"] is not None and task.grasped and force < task.CONTACT_FORCE:
            rec["off_after"] += 1
        return False

    _, info = run_steered_episode(env, policy, pre, post, seed, goal, on_steer=on_steer, stop=stop)
    hover = rec["hover"]
    out = {
        "seed": seed,
        "goal": goal,
        "is_success": bool(info["is_success"]),
        "hover_steering_steps": len(hover),
        "hover_candidates_reaching_pct": _mean(100.0 * h["reaching"] for h in hover),
        "hover_chosen_reaching_pct": _pct(sum(h["chosen_reaches"] for h in hover), len(hover)),
        "hover": hover,
        "visual_success": bool(info["visual_success"]),
        "side": None,
        "erased_pct": None,
        "ink_swept_pct": None,
        "left_unswept_pct": None,
        "ink_centroid_cm": None,
        "swept_centroid_cm": None,
        "x_extent_missed_cm": None,
        "y_extent_missed_cm": None,
        "left_inside_pressed_box_pct": None,
        "off_board_after_last_press": None,
    }
    if task.first_side == 0:
        return out
    side = 0 if task.first_side > 0 else 1
    ink0, ink1, swept = task.initial_ink_map[side], task.ink[side], rec["swept"]
    on_side = np.sign(task.cells[:, 1]) == task.first_side
    inked = ink0 > 0.02
    frame = np.array([100.0, 100.0 * task.first_side])  # cm, y positive away from the board's middle
    out |= {
        "side": "black" if side == 0 else "orange",
        "erased_pct": 100.0 * float(1.0 - ink1.sum() / max(ink0.sum(), 1e-9)),
        "ink_swept_pct": 100.0 * float(ink0[swept].sum() / max(ink0.sum(), 1e-9)),
        "left_unswept_pct": (
            100.0 * float(ink1[~swept].sum() / ink1.sum()) if ink1.sum() > 1e-3 * ink0.sum() else None
        ),
        "ink_centroid_cm": (frame * task.marks_centroid(side)).tolist(),
        "off_board_after_last_press": rec["off_after"] if rec["last_press"] is not None else None,
    }
    pressed = swept & on_side
    if pressed.any():
        lo, hi = task.cells[pressed].min(axis=0), task.cells[pressed].max(axis=0)
        ink_lo, ink_hi = task.cells[inked].min(axis=0), task.cells[inked].max(axis=0)
        missed = 100.0 * (np.maximum(lo - ink_lo, 0.0) + np.maximum(ink_hi - hi, 0.0))
        inside = ((task.cells >= lo) & (task.cells <= hi)).all(axis=1)
        out |= {
            "swept_centroid_cm": (frame * task.cells[pressed].mean(axis=0)).tolist(),
            "x_extent_missed_cm": float(missed[0]),
            "y_extent_missed_cm": float(missed[1]),
            "left_inside_pressed_box_pct": (
                100.0 * float(ink1[inside].sum() / ink1.sum())
                if out["left_unswept_pct"] is not None
                else None
            ),
        }
    return out


def summarise_coverage(episodes: list[dict]) -> dict:
    """Over the episodes that pressed on the board (rows of :func:`coverage_episode`): how much of the ink
    the eraser went over, where what was left lies, and whether the swept area follows the marks (the rank
    correlation over episodes of the ink's centroid with the swept cells' centroid, per axis; the
    scripted expert plans its rows from the marks, so it is near 1 for it)."""
    pressed = [e for e in episodes if e["swept_centroid_cm"] is not None]
    out = {
        "episodes": len(episodes),
        "success_pct": _pct(sum(e["is_success"] for e in episodes), len(episodes)),
        "pressed_pct": _pct(len(pressed), len(episodes)),
    }
    for key in (
        "erased_pct",
        "ink_swept_pct",
        "left_unswept_pct",
        "left_inside_pressed_box_pct",
        "x_extent_missed_cm",
        "y_extent_missed_cm",
    ):
        out[f"mean_{key}"] = _mean(e[key] for e in pressed)
    out["median_off_board_after_last_press"] = _median(e["off_board_after_last_press"] for e in pressed)
    hovered = [e for e in pressed if e.get("hover_steering_steps")]
    out["hovered_pct"] = _pct(len(hovered), len(pressed))
    out["mean_hover_candidates_reaching_pct"] = _mean(e["hover_candidates_reaching_pct"] for e in hovered)
    out["mean_hover_chosen_reaching_pct"] = _mean(e["hover_chosen_reaching_pct"] for e in hovered)
    # the steering steps themselves: was there a candidate coming back down, and was it chosen then?
    steps = [h for e in hovered for h in e.get("hover", [])]
    offered = [h for h in steps if h["reaching"] > 0]
    out["hover_steps"] = len(steps)
    out["hover_steps_offering_a_return_pct"] = _pct(len(offered), len(steps))
    out["return_chosen_when_offered_pct"] = _pct(sum(h["chosen_reaches"] for h in offered), len(offered))
    for axis, name in enumerate("xy"):
        ink = [e["ink_centroid_cm"][axis] for e in pressed]
        swept = [e["swept_centroid_cm"][axis] for e in pressed]
        out[f"centroid_{name}_rank_correlation"] = spearman(ink, swept) if len(pressed) > 2 else None
        out[f"median_centroid_{name}_offset_cm"] = _median(
            abs(a - b) for a, b in zip(ink, swept, strict=True)
        )
    return out


#: the dropper is *lifted* while grasped with its bulb more than this (m) above where it started
LIFT_HEIGHT = 0.01


def hold_episode(env, policy, pre, post, seed: int, goal: str) -> dict:
    """Pipette: how long the lifted dropper stays in the gripper, and what the gripper was commanded when
    it fell.

    Runs a whole episode. The dropper is *lifted* while grasped with its bulb more than 1 cm above where
    it started; a *drop* is a step at which a lifted dropper stops being grasped and its bulb then falls
    more than 2 cm within 5 steps. Each drop records the gripper command of that step and the one before
    (``contact_command`` is the command at which the pads just touch the bulb, ``release_command`` the one
    at which the squeeze force reaches the task's ``RELEASE_FORCE`` and liquid flows), the tip's distance
    to the red cup and to the commanded cup, and the liquid left. ``held_commands`` are the gripper
    commands of every lifted step, ``held_command_changes`` the absolute change of the command from one
    lifted step to the next (how jittery the grip is while it carries).
    """
    from lerobot_vital.envs import scene
    from lerobot_vital.envs.experts import grip_command

    task = env.unwrapped.task_logic
    if task.name != "pipette":
        raise ValueError(f"hold_episode: task {task.name!r} has no dropper (use pipette)")
    series: list[tuple] = []

    def stop(step: int, info: dict) -> bool:
        tip = task.tip()
        series.append(
            (
                task.grasped,
                float(task.object_pos()[2]),
                float(np.linalg.norm(tip[:2] - task.red_cup())),
                float(np.linalg.norm(tip[:2] - task.cups[goal])),
                float(task.remaining),
            )
        )
        return False

    prefix, info = run_steered_episode(env, policy, pre, post, seed, goal, stop=stop)
    grips = [float(a[6]) for a in prefix[: len(series)]]  # stop() is not called on the episode's last step
    grasped = [s[0] for s in series]
    bulb_z = np.array([s[1] for s in series])
    start_z = bulb_z[0]  # after the first step: the gripper starts above the dropper
    lifted = [g and z > start_z + LIFT_HEIGHT for g, z in zip(grasped, bulb_z, strict=True)]
    drops = []
    for k in range(1, len(series)):
        if lifted[k - 1] and not grasped[k] and bulb_z[k - 1] - bulb_z[min(k + 5, len(series) - 1)] > 0.02:
            drops.append(
                {
                    "step": k,
                    "command": grips[k],
                    "previous_command": grips[k - 1],
                    "to_red_cup_cm": 100 * series[k][2],
                    "to_goal_cup_cm": 100 * series[k][3],
                    "remaining": series[k][4],
                }
            )
    half_width = scene.BULB_HALF[1]
    return {
        "seed": seed,
        "goal": goal,
        "grasp_step": next((k for k, g in enumerate(grasped) if g), None),
        "lifted_steps": int(sum(lifted)),
        "held_commands": [g for g, up in zip(grips, lifted, strict=True) if up],
        "held_command_changes": [
            abs(grips[k] - grips[k - 1]) for k in range(1, len(grips)) if lifted[k - 1] and lifted[k]
        ],
        "drops": drops,
        "contact_command": grip_command(half_width, 0.0),
        "release_command": grip_command(half_width, task.RELEASE_FORCE),
        "first_cup": task.first_cup,
        "transferred": float(info.get("transferred", 0.0)),
        "visual_success": bool(info["visual_success"]),
        "contact_success": bool(info["contact_success"]),
    }


#: a change of the gripper command between two lifted steps larger than this is a jump: the expert holds
#: 0.05-0.09 above the contact command, so one such jump down can open the pads off the bulb.
GRIP_JUMP = 0.05


def summarise_hold(episodes: list[dict]) -> dict:
    """Shares of episodes that grasped, lifted and dropped the dropper; the lifted steps' gripper commands
    against the contact and release commands, and how much they change from step to step; the drops'
    commands; where the drops happened."""
    if not episodes:
        raise ValueError("summarise_hold: no episodes")
    contact, release = episodes[0]["contact_command"], episodes[0]["release_command"]
    held = np.array([c for e in episodes for c in e["held_commands"]], dtype=float)
    changes = np.array([c for e in episodes for c in e["held_command_changes"]], dtype=float)
    drops = [d for e in episodes for d in e["drops"]]
    count = len(episodes)

    lifted = [e for e in episodes if e["lifted_steps"]]
    return {
        "episodes": count,
        "contact_command": contact,
        "release_command": release,
        "grasped_pct": _pct(sum(e["grasp_step"] is not None for e in episodes), count),
        "lifted_pct": _pct(len(lifted), count),
        "median_lifted_steps": _median(e["lifted_steps"] for e in lifted),
        "dropped_pct": _pct(sum(bool(e["drops"]) for e in episodes), count),
        "drops": len(drops),
        "held_command_mean": float(held.mean()) if held.size else None,
        "held_command_std": float(held.std()) if held.size else None,
        "held_below_contact_pct": _pct(int((held < contact).sum()), held.size),
        "held_above_release_pct": _pct(int((held > release).sum()), held.size),
        "held_command_change_median": _median(changes.tolist()),
        "held_command_jumps_pct": _pct(int((changes > GRIP_JUMP).sum()), changes.size),
        "drops_at_or_after_command_below_contact_pct": _pct(
            sum(min(d["command"], d["previous_command"]) < contact for d in drops), len(drops)
        ),
        "median_drop_command": _median(d["command"] for d in drops),
        "drops_within_5cm_of_red_cup_pct": _pct(sum(d["to_red_cup_cm"] < 5 for d in drops), len(drops)),
        "reached_a_cup_pct": _pct(sum(e["first_cup"] is not None for e in episodes), count),
        "visual_success_pct": _pct(sum(e["visual_success"] for e in episodes), count),
    }


def phase_switch_episode(
    env,
    policy,
    pre,
    post,
    seed: int,
    goal: str,
    verifiers: dict,
    plans: dict,
    camera: str = "observation.images.front",
    threshold: float = 0.7,
    every: int = 8,
) -> dict:
    """Pipette: when does the first phase's visual objective pass ``threshold``, and where is the dropper
    then?

    Runs a whole episode. Every ``every`` steps (the steering steps of an 8-action chunk) it keeps the real
    ``camera`` frame and the simulator's state: whether the dropper is *lifted* (grasped, bulb more than
    1 cm above its start) and the tip's distance to the commanded cup. Each of ``verifiers`` (``{name:
    visual verifier}``) then scores every kept frame on its own under the first phase's visual text of
    ``plans`` (``{instruction: PhasePlan}``); a steered ``policy`` also reports its own per-step visual
    reward from its trace (``visual_reward``: the best candidate's imagined score; the real frame's in the
    tactile-only modes). For each, the first step at or over ``threshold`` in the first phase and the state there.
    """
    task = env.unwrapped.task_logic
    if task.name != "pipette":
        raise ValueError(f"phase_switch_episode: task {task.name!r} is not pipette")
    states: list[dict] = []
    frames: list[torch.Tensor] = []
    start_z: list[float] = []

    def observe(batch: dict):
        step = len(states)
        bulb_z = float(task.object_pos()[2])
        if not start_z:
            start_z.append(bulb_z)
        states.append(
            {
                "lifted": bool(task.grasped) and bulb_z > start_z[0] + LIFT_HEIGHT,
                "to_goal_cup_cm": 100 * float(np.linalg.norm(task.tip()[:2] - task.cups[goal])),
            }
        )
        if step % every == 0:
            frames.append(batch[camera][0].clone())
        return pre(batch)

    trace = getattr(policy, "trace", None)
    first_record = len(trace) if trace is not None else 0
    _, info = run_steered_episode(env, policy, observe, post, seed, goal)
    instruction = env.unwrapped.task_description
    if instruction not in plans:
        raise KeyError(f"phase_switch_episode: no phase plan for {instruction!r}; known: {sorted(plans)}")
    text = plans[instruction].phases[0].visual
    kept_steps = list(range(0, len(states), every))

    def first_pass(steps: list[int], rewards: list[float]) -> dict:
        step = next((s for s, r in zip(steps, rewards, strict=True) if r >= threshold), None)
        return {
            "rewards": rewards,
            "pass_step": step,
            "lifted_at_pass": None if step is None else states[step]["lifted"],
            "to_goal_cup_cm_at_pass": None if step is None else states[step]["to_goal_cup_cm"],
        }

    scored = {}
    with torch.inference_mode():
        for name, verifier in verifiers.items():
            rewards = verifier.score(torch.stack(frames), text).float().tolist()
            scored[name] = first_pass(kept_steps, rewards)
    if trace is not None:
        records = [r for r in trace[first_record:] if r["phase"] == 0 and r["visual_reward"] is not None]
        scored["policy"] = first_pass([r["step"] for r in records], [r["visual_reward"] for r in records])
    return {
        "seed": seed,
        "goal": goal,
        "lifted_steps": sum(s["lifted"] for s in states),
        "closest_to_goal_cup_cm": min(s["to_goal_cup_cm"] for s in states),
        "first_cup": task.first_cup,
        "visual_success": bool(info["visual_success"]),
        "contact_success": bool(info["contact_success"]),
        "scores": scored,
    }


def summarise_phase_switch(episodes: list[dict], reach_cm: float) -> dict:
    """Per scorer (each verifier, and ``policy`` for a steered policy's own rewards): the share of
    episodes whose first phase passes, the share that pass while the dropper is not lifted (a false pass:
    nothing can be over the cup), the share that pass with the tip more than ``reach_cm`` from the commanded
    cup, and the median step and tip distance at the pass."""
    if not episodes:
        raise ValueError("summarise_phase_switch: no episodes")
    count = len(episodes)
    out = {
        "episodes": count,
        "lifted_pct": _pct(sum(e["lifted_steps"] > 0 for e in episodes), count),
        "reached_goal_cup_pct": _pct(sum(e["first_cup"] == e["goal"] for e in episodes), count),
    }
    for name in episodes[0]["scores"]:
        passes = [e["scores"][name] for e in episodes if e["scores"][name]["pass_step"] is not None]
        out[name] = {
            "passed_pct": _pct(len(passes), count),
            "passed_not_lifted_pct": _pct(sum(not p["lifted_at_pass"] for p in passes), count),
            "passed_away_from_cup_pct": _pct(
                sum(p["to_goal_cup_cm_at_pass"] > reach_cm for p in passes), count
            ),
            "median_pass_step": _median(p["pass_step"] for p in passes),
            "median_to_goal_cup_cm_at_pass": _median(p["to_goal_cup_cm_at_pass"] for p in passes),
        }
    return out


def image_features(policy, batch: dict, camera: str, random_crop: bool = False) -> torch.Tensor:
    """(B, 2K) spatial-softmax keypoints of a LeRobot diffusion policy's image encoder for one camera of a
    preprocessed batch, with its eval-time centre crop or (``random_crop``) its training-time random one."""
    encoder = policy.diffusion.rgb_encoder
    if isinstance(encoder, torch.nn.ModuleList):  # use_separate_rgb_encoder_per_camera
        encoder = encoder[list(policy.config.image_features).index(camera)]
    x = batch[camera]
    if encoder.resize is not None:
        x = encoder.resize(x)
    if encoder.do_crop:
        x = encoder.maybe_random_crop(x) if random_crop else encoder.center_crop(x)
    return torch.flatten(encoder.pool(encoder.backbone(x)), start_dim=1)


def probe_position(features, positions, train_fraction: float = 2 / 3, ridge: float = 1.0) -> dict:
    """How well a linear map of ``features`` (N, D) recovers ``positions`` (N, P): ridge regression on
    standardised features fitted on the first ``train_fraction`` of the rows, median Euclidean error on the
    rest, next to the error of always answering the training rows' mean position."""
    x, y = np.asarray(features, np.float64), np.asarray(positions, np.float64)
    if len(x) != len(y):
        raise ValueError(f"features has {len(x)} rows, positions {len(y)}")
    n = int(round(train_fraction * len(x)))
    if not 2 <= n <= len(x) - 2:
        raise ValueError(f"train_fraction={train_fraction} leaves {n} of {len(x)} rows for fitting")
    mu, sd = x[:n].mean(0), x[:n].std(0) + 1e-6
    design = np.c_[(x - mu) / sd, np.ones(len(x))]
    w = np.linalg.solve(design[:n].T @ design[:n] + ridge * np.eye(design.shape[1]), design[:n].T @ y[:n])
    return {
        "median_error": float(np.median(np.linalg.norm(design[n:] @ w - y[n:], axis=1))),
        "mean_baseline_error": float(np.median(np.linalg.norm(y[n:] - y[:n].mean(0), axis=1))),
        "train": n,
        "test": len(x) - n,
    }
