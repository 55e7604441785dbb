"""Configuration of the ViTaL steered policy."""

from __future__ import annotations

from dataclasses import dataclass, field, fields

from lerobot.configs.policies import PreTrainedConfig
from lerobot.configs.types import NormalizationMode
from lerobot.optim.optimizers import AdamWConfig

from lerobot_vital.steering.steerer import (
    LOOKAHEAD_ACTIONS,
    LOOKAHEAD_NOISE,
    MODES,
    TACTILE_MODES,
    VISUAL_MODES,
)

PHASE_SWITCH_SOURCES = ("imagined", "observed")


@PreTrainedConfig.register_subclass("vital_steered")
@dataclass
class VitalSteeredConfig(PreTrainedConfig):
    """Inference-time steering of a frozen LeRobot diffusion policy with a visuo-tactile world model.

    Inputs: whatever the base diffusion policy consumes (its cameras and ``observation.state``, normalised
    by the base policy's own preprocessor) plus, for the world model, the tactile image key it was trained
    on (e.g. ``observation.images.gelsight``). Output: ``action`` chunks of the base policy's
    ``n_action_steps``, in the base policy's normalised space (the base postprocessor unnormalises them).
    The base policy's weights are never changed.

    Args:
        base_policy_path: Local directory or Hub id of a policy trained with
            ``lerobot-train --policy.type=diffusion`` (with its saved processors). Required.
        base_policy_revision: Hub revision of the base policy.
        world_model_path: Directory or Hub id of a ``lerobot-vital-train-world-model`` checkpoint. Needed by
            every mode except ``base``.
        visual_verifier_path: Directory, Hub id or spec of a visual verifier (see
            ``lerobot_vital.verifiers.load_visual_verifier``). Needed by the visual modes; optional in the
            tactile modes, where it only drives phase switches on the real frame.
        tactile_verifier_path: Directory, Hub id or spec of a tactile verifier. Needed by the tactile modes.
        tactile_world_model_path: Optional second world model (directory or Hub id) whose one-block tactile
            prediction the tactile stage scores and the edit differentiates, while ``world_model_path``
            still imagines the visual lookahead: e.g. the same world model with its dynamics trained on
            further rollouts (``lerobot-vital-train-world-model --init_from``), where a latent visual
            verifier is bound to the first one's weights. Same tactile key, block size and action size.
            None: the world model serves both stages (the paper).
        phase_plan_path: YAML phase plan (``configs/phase_plans/*.yaml``). Without it every instruction is
            one phase whose visual objective is the instruction itself (tactile modes need a plan).
        mode: One of ``base``, ``visual_lookahead``, ``tactile_sampling``, ``tactile_guidance``,
            ``naive_fusion``, ``vital`` (the paper's Sec. 5.1/5.3 methods).
        num_candidates: N action chunks sampled in one batch (ignored by ``base`` and ``tactile_guidance``).
        lookahead_horizon: H, the visual lookahead in env steps; a multiple of the base policy's
            ``n_action_steps`` (h). 8 and 16 are the paper's visual lookahead baselines.
        edit_steps: K, how many of the last DDIM inference steps the tactile edit re-runs.
        guidance_scale: lambda, the scale of the unit-normalised tactile gradient.
        guidance_steps: ``tactile_guidance`` only: how many of the last DDIM inference steps of its
            denoising from pure noise are guided; the earlier ones run unguided, as guidance below a start
            timestep in Latent Policy Barrier. The default 4 is the paper's K, so the baseline guides as many
            steps, as strongly, as ViTaL's edit does. 0 guides every step (DynaGuide-style); on the
            simulated insertion task that grasped the peg in 0 of 20 trials, 4 in 8 (the base policy 12).
        phase_threshold: visual reward in [0, 1] that advances a phase whose plan gives no explicit rule.
        phase_switch_on: which visual reward a ``visual_threshold`` phase rule reads. ``imagined`` (the
            paper's rule) reads the best candidate's score on its imagined final frame; ``observed`` reads
            the verifier's score on the current real frame, so a world model that imagines the goal reached
            cannot end a phase early. Tactile-only modes have no imagined scores and always read the real
            frame. The trace records both (``visual_reward``, and ``observed_visual_reward`` where the real
            frame is scored).
        min_visual_spread: visual scores spread over the candidates (max - min) by less than this are
            taken as uninformative: visual lookahead and ViTaL execute the first sample, a plain
            base-policy chunk (ViTaL does not edit it: there is no selected mode to refine), and naive
            fusion ranks by touch alone. 0 (the paper) always follows the visual ranking.
        verifier_camera: camera whose imagined final frame the visual verifier scores.
        lookahead_noise: the noise of the policy's later chunks in the lookahead (queried on imagined
            frames): ``independent`` draws per candidate; ``shared`` one draw for all the candidates of a
            steering step (common random numbers), so their imagined futures differ by their own first
            chunks and not by the later chunks' noise. The same amount is drawn either way.
        lookahead_actions: where the lookahead's later chunks come from: ``requery`` (the paper) queries
            the policy on the world model's decoded imagined frames; ``planned`` rolls out the rest of each
            candidate's own sampled horizon while it lasts (a 16-action horizon that executes 8 plans the
            second chunk of a 16-step lookahead), so no imagined frame is decoded for the policy and the
            policy is sampled once per steering step; the policy is queried for chunks past the horizon.
            Either way the same noise is drawn.
        lookahead_draws: how many times each candidate's later lookahead chunks are drawn from the policy
            (each draw imagined to the end); its visual score is the mean over the draws. 1 is the paper;
            more estimates the candidate's expected outcome instead of one draw's, at that many times the
            cost of the later chunks.
        execute_steps: how many actions of each steered chunk run before the policy steers again; None
            runs the base policy's ``n_action_steps`` (h, the paper's 8). Fewer re-plans more often: each
            steering step still samples, imagines and edits whole h-action chunks from the current
            observation, and only the first ``execute_steps`` of the chosen, edited chunk are executed.
        num_inference_steps: DDIM steps for the base sampler and the edit schedule; None keeps the base
            policy's own setting.
        sampling_eta: stochasticity of the DDIM updates of every chunk the steered policy samples from the
            base policy (candidates, the lookahead's later chunks, the base mode's chunk; not tactile
            guidance's guided denoising nor the edit). 0 (LeRobot's deterministic DDIM sampler) draws noise
            once per chunk, so candidates differ by their initial noise only; eta > 0 adds fresh noise at
            every DDIM update from the steering generator (1: DDPM-like ancestral sampling). On the
            simulated wiping task eta = 1 left the candidates no further apart in what they erase.
        noise_scale: standard deviation of the initial noise each steering step draws its chunks from (the
            N candidates; the base mode's one chunk). 1 is the base policy's own sampling; above 1 spreads
            the candidates further apart (a sampling temperature). The lookahead's later chunks, the edit's
            re-noising and the per-update noise of ``sampling_eta`` keep the standard normal.
        seed: seed of the steering noise; the k-th ``reset()`` after construction (lerobot-eval resets
            before every episode) re-seeds it with ``seed + k``, so a run is reproducible and its episodes
            draw different noise. None draws from torch's global generator.
        trace_path: JSON-lines file receiving one record per steering step (chosen candidate, rewards,
            the tactile edit's shift per action dimension, phase, timing). Records are also kept in
            ``policy.trace``.
        rerun_path: ``.rrd`` file receiving a rerun recording of every steering step, written as the
            policy steers (``rerun <file>`` opens it): the real camera and GelSight frames, every
            candidate's imagined final frame and the chosen one's decoded views, the candidates' visual
            and tactile scores, the rewards, the candidates', anchor's and executed chunk's paths, the
            executed actions, the phase and the timing (``lerobot_vital.steering.recording``). An existing
            file is never overwritten. Not saved with the policy.
    """

    base_policy_path: str | None = None
    base_policy_revision: str | None = None
    world_model_path: str | None = None
    visual_verifier_path: str | None = None
    tactile_verifier_path: str | None = None
    tactile_world_model_path: str | None = None
    phase_plan_path: str | None = None

    mode: str = "vital"
    num_candidates: int = 10
    lookahead_horizon: int = 16
    edit_steps: int = 4
    guidance_scale: float = 10.0
    guidance_steps: int = 4
    phase_threshold: float = 0.7
    phase_switch_on: str = "imagined"
    min_visual_spread: float = 0.0
    verifier_camera: str = "observation.images.front"
    lookahead_noise: str = "independent"
    lookahead_actions: str = "requery"
    lookahead_draws: int = 1
    execute_steps: int | None = None
    num_inference_steps: int | None = None
    sampling_eta: float = 0.0
    noise_scale: float = 1.0

    seed: int | None = 0
    trace_path: str | None = None
    rerun_path: str | None = None

    # Unused by the wrapper (the base policy's processors do the normalisation); kept for LeRobot's API.
    normalization_mapping: dict[str, NormalizationMode] = field(
        default_factory=lambda: {
            "VISUAL": NormalizationMode.MEAN_STD,
            "STATE": NormalizationMode.MIN_MAX,
            "ACTION": NormalizationMode.MIN_MAX,
        }
    )

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.mode not in MODES:
            raise ValueError(f"policy.mode={self.mode!r} is not one of {list(MODES)}")
        if self.num_candidates < 1:
            raise ValueError(f"policy.num_candidates must be >= 1, got {self.num_candidates}")
        if self.edit_steps < 0:
            raise ValueError(f"policy.edit_steps must be >= 0, got {self.edit_steps}")
        if self.guidance_steps < 0:
            raise ValueError(f"policy.guidance_steps must be >= 0, got {self.guidance_steps}")
        if self.guidance_scale < 0:
            raise ValueError(f"policy.guidance_scale must be >= 0, got {self.guidance_scale}")
        if self.lookahead_horizon < 1:
            raise ValueError(f"policy.lookahead_horizon must be >= 1, got {self.lookahead_horizon}")
        if not 0.0 <= self.min_visual_spread <= 1.0:
            raise ValueError(f"policy.min_visual_spread must be in [0, 1], got {self.min_visual_spread}")
        if self.lookahead_noise not in LOOKAHEAD_NOISE:
            raise ValueError(
                f"policy.lookahead_noise={self.lookahead_noise!r} is not one of {list(LOOKAHEAD_NOISE)}"
            )
        if self.lookahead_actions not in LOOKAHEAD_ACTIONS:
            raise ValueError(
                f"policy.lookahead_actions={self.lookahead_actions!r} is not one of {list(LOOKAHEAD_ACTIONS)}"
            )
        if self.lookahead_draws < 1:
            raise ValueError(f"policy.lookahead_draws must be >= 1, got {self.lookahead_draws}")
        if self.execute_steps is not None and self.execute_steps < 1:
            raise ValueError(f"policy.execute_steps must be >= 1 or None, got {self.execute_steps}")
        if self.phase_switch_on not in PHASE_SWITCH_SOURCES:
            raise ValueError(
                f"policy.phase_switch_on={self.phase_switch_on!r} is not one of {list(PHASE_SWITCH_SOURCES)}"
            )
        if not 0.0 <= self.sampling_eta <= 1.0:
            raise ValueError(f"policy.sampling_eta must be in [0, 1], got {self.sampling_eta}")
        if not self.noise_scale > 0.0:
            raise ValueError(f"policy.noise_scale must be > 0, got {self.noise_scale}")
        if not 0.0 <= self.phase_threshold <= 1.0:
            raise ValueError(f"policy.phase_threshold must be in [0, 1], got {self.phase_threshold}")

    @property
    def needs_world_model(self) -> bool:
        return self.mode != "base"

    @property
    def needs_visual_verifier(self) -> bool:
        return self.mode in VISUAL_MODES

    @property
    def needs_tactile_verifier(self) -> bool:
        return self.mode in TACTILE_MODES

    # --- LeRobot's PreTrainedConfig API (nothing here is trained) ---------------------------------
    def get_optimizer_preset(self) -> AdamWConfig:
        return AdamWConfig(lr=1e-4)

    def get_scheduler_preset(self) -> None:
        return None

    def validate_features(self) -> None:
        if self.input_features and self.verifier_camera not in self.input_features and self.image_features:
            raise ValueError(
                f"policy.verifier_camera={self.verifier_camera!r} is not an input feature; available: "
                f"{sorted(self.image_features)}"
            )

    @property
    def observation_delta_indices(self) -> None:
        return None

    @property
    def action_delta_indices(self) -> None:
        return None

    @property
    def reward_delta_indices(self) -> None:
        return None


def steering_settings(saved: dict) -> dict[str, bool | int | float | str]:
    """The steering settings in a saved steered-policy config (``saved``, its ``config.json``): the scalar
    fields this config adds to LeRobot's ``PreTrainedConfig``, component paths and revisions aside
    (``mode``, ``edit_steps``, ``guidance_scale``, ...), those ``saved`` gives a value."""
    lerobots = {f.name for f in fields(PreTrainedConfig)}
    names = [
        f.name
        for f in fields(VitalSteeredConfig)
        if f.name not in lerobots and not f.name.endswith(("_path", "_revision"))
    ]
    return {n: saved[n] for n in names if isinstance(saved.get(n), (bool, int, float, str))}
