"""``VitalSteeredPolicy``: a LeRobot policy that steers a frozen diffusion policy with vision and touch.

The LeRobot face is kept thin (queues, ``select_action``, ``predict_action_chunk``, saving); the maths is
in ``lerobot_vital.steering`` (``Steerer``), with the world model and verifiers behind the interfaces of
``lerobot_vital.steering.interfaces``.
"""

from __future__ import annotations

import builtins
import json
import logging
import os
import shutil
from collections import deque
from dataclasses import replace
from pathlib import Path
from typing import TypeVar

import torch
from huggingface_hub import snapshot_download
from lerobot.configs.policies import PreTrainedConfig
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.processor import NormalizerProcessorStep
from torch import Tensor

from lerobot_vital.steering.codec import PolicyCodec
from lerobot_vital.steering.interfaces import (
    STATE_KEY,
    LatentVisualVerifier,
    LatentWorldModel,
    TactileVerifier,
    VisualVerifier,
    image_keys_of,
)
from lerobot_vital.steering.phases import Phase, PhasePlan, PhaseTracker, load_phase_plans
from lerobot_vital.steering.recording import SteeringRecording
from lerobot_vital.steering.sampling import DiffusionSampler
from lerobot_vital.steering.steerer import Steerer, SteeringResult

from .configuration_vital_steered import VitalSteeredConfig
from .processor_vital_steered import load_base_processors

logger = logging.getLogger(__name__)
T = TypeVar("T", bound="VitalSteeredPolicy")

ACTION = "action"
#: sub-folders of a saved steered policy
BASE_DIR, WM_DIR, VISUAL_DIR, TACTILE_DIR, TACTILE_WM_DIR, PLAN_FILE = (
    "base_policy",
    "world_model",
    "visual_verifier",
    "tactile_verifier",
    "tactile_world_model",
    "phase_plans.yaml",
)
#: the config's component paths, which ``save_pretrained`` makes relative and ``from_pretrained`` resolves
PATH_FIELDS = (
    "base_policy_path",
    "world_model_path",
    "visual_verifier_path",
    "tactile_verifier_path",
    "tactile_world_model_path",
    "phase_plan_path",
)


def resolve_component_paths(paths: dict[str, str | None], root: str | Path) -> dict[str, str | None]:
    """A saved steered policy's component paths (``PATH_FIELDS`` values from its config) resolved against its
    folder ``root``: a relative path that exists there becomes ``root / path``; absolute paths, Hub ids and
    verifier specs stay as they are."""
    return {
        f: str(Path(root) / v) if v and not os.path.isabs(v) and (Path(root) / v).exists() else v
        for f, v in paths.items()
    }


def lookahead_reads(num_chunks: int, block_size: int) -> int:
    """The lookahead horizon (steps) a latent visual verifier that reads the last ``num_chunks`` imagined
    chunks needs from a world model of ``block_size``-action blocks: the steered policy refuses a shorter
    ``lookahead_horizon``, and the experiment pipeline skips methods that imagine less."""
    return num_chunks * block_size


def load_base_policy(path: str, revision: str | None, device: str | None):
    """Load a LeRobot ``diffusion`` policy, refusing anything else; never downloads backbone weights."""
    from lerobot.policies.diffusion.modeling_diffusion import DiffusionPolicy

    try:
        cfg = PreTrainedConfig.from_pretrained(path, revision=revision)
    except Exception as err:  # noqa: BLE001 - re-raised with the field name
        raise ValueError(f"policy.base_policy_path={path!r}: cannot load a policy config ({err})") from err
    if cfg.type != "diffusion":
        raise ValueError(
            f"policy.base_policy_path={path!r} is a {cfg.type!r} policy; vital_steered wraps a 'diffusion' "
            "policy (trained with lerobot-train --policy.type=diffusion)"
        )
    cfg.pretrained_backbone_weights = None  # the checkpoint holds the weights
    if device is not None:
        cfg.device = device
    policy = DiffusionPolicy.from_pretrained(path, config=cfg, revision=revision)
    policy.eval()
    for p in policy.parameters():
        p.requires_grad_(False)
    return policy


def _as_history(key: str, value: Tensor) -> Tensor:
    """(B, ...) or (B, n_obs_steps, ...) -> (B, n_obs_steps, ...) for a state (B, S) or image (B, C, H, W)."""
    unstacked_dims = 2 if key == STATE_KEY else 4
    return value.unsqueeze(1) if value.dim() == unstacked_dims else value


def _load_component(kind: str, spec: str | None):
    if spec is None:
        return None
    if kind == "world_model":
        from lerobot_vital.world_model import load_world_model

        return load_world_model(spec)
    from lerobot_vital import verifiers

    return (verifiers.load_visual_verifier if kind == "visual" else verifiers.load_tactile_verifier)(spec)


class VitalSteeredPolicy(PreTrainedPolicy):
    """ViTaL around a LeRobot diffusion policy; every paper baseline is a ``mode`` of it."""

    config_class = VitalSteeredConfig
    name = "vital_steered"

    def __init__(
        self,
        config: VitalSteeredConfig,
        world_model: LatentWorldModel | None = None,
        visual_verifier: VisualVerifier | None = None,
        tactile_verifier: TactileVerifier | None = None,
        tactile_world_model: LatentWorldModel | None = None,
        **kwargs,
    ) -> None:
        """Components given as arguments take precedence over the config's paths (handy in code/tests)."""
        super().__init__(config)
        if not config.base_policy_path:
            raise ValueError(
                "policy.base_policy_path is required: a directory or Hub id of a policy trained with "
                "lerobot-train --policy.type=diffusion"
            )
        self.config = config
        self.base = load_base_policy(config.base_policy_path, config.base_policy_revision, config.device)
        if config.num_inference_steps is not None:
            self.base.diffusion.num_inference_steps = config.num_inference_steps
        self.base_preprocessor, self.base_postprocessor = load_base_processors(
            config.base_policy_path, config.base_policy_revision, config.device
        )
        normalizers = [s for s in self.base_preprocessor.steps if isinstance(s, NormalizerProcessorStep)]
        if not normalizers:
            raise ValueError(f"policy.base_policy_path={config.base_policy_path!r}: no normalizer step saved")
        self.codec = PolicyCodec.from_normalizer_step(normalizers[0])
        self.sampler = DiffusionSampler(self.base, eta=config.sampling_eta)

        self.world_model = world_model or (
            _load_component("world_model", config.world_model_path) if config.needs_world_model else None
        )
        self.visual_verifier = visual_verifier or _load_component("visual", config.visual_verifier_path)
        self.tactile_verifier = tactile_verifier or _load_component("tactile", config.tactile_verifier_path)
        self.tactile_world_model = tactile_world_model or (
            _load_component("world_model", config.tactile_world_model_path)
            if config.needs_tactile_verifier
            else None
        )
        self._check_components()
        self.plans: dict[str, PhasePlan] = (
            load_phase_plans(config.phase_plan_path, config.phase_threshold) if config.phase_plan_path else {}
        )
        if config.needs_tactile_verifier and not self.plans:
            raise ValueError(f"policy.mode={config.mode!r} needs policy.phase_plan_path (tactile objectives)")

        self.steerer = Steerer(
            self.sampler,
            self.codec,
            mode=config.mode,
            world_model=self.world_model,
            visual_verifier=self.visual_verifier,
            tactile_verifier=self.tactile_verifier,
            num_candidates=config.num_candidates,
            lookahead_horizon=config.lookahead_horizon,
            edit_steps=config.edit_steps,
            guidance_scale=config.guidance_scale,
            guidance_steps=config.guidance_steps,
            verifier_camera=config.verifier_camera,
            min_visual_spread=config.min_visual_spread,
            lookahead_noise=config.lookahead_noise,
            lookahead_actions=config.lookahead_actions,
            lookahead_draws=config.lookahead_draws,
            noise_scale=config.noise_scale,
            tactile_world_model=self.tactile_world_model,
        )
        self.trace: list[dict] = []
        self.recording = (
            SteeringRecording(
                config.rerun_path,
                self.codec,
                self.sampler.executed,
                self.world_model,
                config.verifier_camera,
            )
            if config.rerun_path
            else None
        )
        self._resets = -1  # reset() counts episodes: the k-th one seeds the steering noise with seed + k
        self.reset()

    # ----------------------------------------------------------------------------------------------
    def _check_components(self) -> None:
        cfg, wm, s = self.config, self.world_model, self.sampler
        need = {
            "world_model_path": (cfg.needs_world_model, wm),
            "visual_verifier_path": (cfg.needs_visual_verifier, self.visual_verifier),
            "tactile_verifier_path": (cfg.needs_tactile_verifier, self.tactile_verifier),
        }
        for field_name, (needed, component) in need.items():
            if needed and component is None:
                raise ValueError(f"policy.mode={cfg.mode!r} needs policy.{field_name}")
        if cfg.execute_steps is not None and cfg.execute_steps > s.n_action_steps:
            raise ValueError(
                f"policy.execute_steps={cfg.execute_steps} is larger than the base policy's "
                f"n_action_steps={s.n_action_steps}, the chunk each steering step plans"
            )
        num_steps = self.base.diffusion.num_inference_steps
        if cfg.edit_steps > num_steps:
            raise ValueError(
                f"policy.edit_steps={cfg.edit_steps} is larger than the inference schedule ({num_steps} steps)"
            )
        if wm is None:
            return
        if wm.action_dim != s.action_dim:
            raise ValueError(
                f"policy.world_model_path: world model action_dim={wm.action_dim} does not match the base "
                f"policy's action size {s.action_dim}"
            )
        if wm.block_size != s.n_action_steps:
            raise ValueError(
                f"policy.world_model_path: world model block_size={wm.block_size} must equal the base "
                f"policy's n_action_steps={s.n_action_steps} (one block per executed chunk)"
            )
        missing = [k for k in s.image_keys if k not in wm.camera_keys and k != wm.tactile_key]
        if missing:
            raise ValueError(
                f"policy.world_model_path: the base policy's cameras {missing} are not predicted by the "
                f"world model (it predicts {wm.camera_keys} + tactile {wm.tactile_key!r})"
            )
        if cfg.needs_visual_verifier and cfg.verifier_camera not in wm.camera_keys:
            raise ValueError(
                f"policy.verifier_camera={cfg.verifier_camera!r} is not a world-model camera {wm.camera_keys}"
            )
        if cfg.needs_visual_verifier and isinstance(self.visual_verifier, LatentVisualVerifier):
            latent_keys = [*image_keys_of(wm), STATE_KEY]
            unknown = [k for k in self.visual_verifier.latent_keys if k not in latent_keys]
            if unknown:
                raise ValueError(
                    f"policy.visual_verifier_path: the latent verifier reads {unknown}, which the world "
                    f"model does not predict (its latents: {latent_keys})"
                )
            head = getattr(self.visual_verifier, "config", None)
            noise = getattr(head, "lookahead_noise", None)
            if noise and noise != cfg.lookahead_noise:
                logger.warning(
                    "policy.visual_verifier_path: the latent verifier learnt on lookahead_noise=%r; this policy "
                    "imagines with policy.lookahead_noise=%r",
                    noise,
                    cfg.lookahead_noise,
                )
            trained_on = getattr(head, "world_model_fingerprint", None)
            if trained_on and trained_on != (have := wm.fingerprint()):
                raise ValueError(
                    f"policy.visual_verifier_path: the latent verifier learnt on the latents of another world "
                    f"model (fingerprint {trained_on}, policy.world_model_path has {have}); its "
                    "scores mean nothing on these latents: train one on this world model "
                    "(lerobot-vital-train-latent-verifier --policy_path=<a policy with it>)"
                )
            if cfg.lookahead_horizon < lookahead_reads(self.visual_verifier.num_chunks, wm.block_size):
                raise ValueError(
                    f"policy.visual_verifier_path: the latent verifier reads {self.visual_verifier.num_chunks} "
                    f"chunks of the lookahead; policy.lookahead_horizon={cfg.lookahead_horizon} imagines "
                    f"{cfg.lookahead_horizon // wm.block_size}"
                )
        if cfg.needs_tactile_verifier and wm.tactile_key is None:
            raise ValueError(f"policy.mode={cfg.mode!r} needs a world model with a tactile stream")
        twm = self.tactile_world_model
        if twm is not None:
            mine = (twm.tactile_key, twm.block_size, twm.action_dim, getattr(twm, "tactile_window", 1))
            theirs = (wm.tactile_key, wm.block_size, wm.action_dim, getattr(wm, "tactile_window", 1))
            if mine != theirs:
                raise ValueError(
                    "policy.tactile_world_model_path: (tactile key, block size, action size, tactile window) "
                    f"= {mine} must match policy.world_model_path's {theirs}"
                )
        if cfg.needs_visual_verifier and cfg.lookahead_horizon % wm.block_size:
            raise ValueError(
                f"policy.lookahead_horizon={cfg.lookahead_horizon} must be a multiple of h={wm.block_size}"
            )

    def get_optim_params(self) -> dict:
        return {}

    def forward(self, batch: dict[str, Tensor]) -> tuple[Tensor, None]:
        raise NotImplementedError(
            "vital_steered is inference-time only: train the base with lerobot-train --policy.type=diffusion "
            "and the world model with lerobot-vital-train-world-model"
        )

    def reseed(self, seed: int) -> None:
        """Make the next :meth:`reset` seed the steering noise with ``seed`` (and the k-th after it with
        ``seed + k``): an episode that must not depend on the episodes run before it in this process."""
        self.config.seed, self._resets = seed, -1

    def reset(self) -> None:
        """Clear queues and phase state; re-seed the steering noise (call on env.reset()).

        The k-th reset since construction seeds the noise with ``config.seed + k``: a run of episodes is
        reproducible, and its episodes do not all draw the same noise.
        """
        n_obs = self.sampler.n_obs_steps
        self._queues = {k: deque(maxlen=n_obs) for k in self.sampler.input_keys}
        window = getattr(self.world_model, "tactile_window", 1) if self.world_model is not None else 1
        self._tactile = deque(maxlen=window)
        self._actions: deque[Tensor] = deque(maxlen=self.sampler.n_action_steps)
        self._trackers: list[PhaseTracker] | None = None
        self._step = 0
        #: inputs and result of the latest steering step (history, raw_observation, phases, result)
        self.last_steering: dict | None = None
        device = next(self.base.parameters()).device
        self.generator = None
        self._resets += 1
        if self.config.seed is not None:
            self.generator = torch.Generator(device=device).manual_seed(self.config.seed + self._resets)
        for verifier in (self.visual_verifier,):
            if verifier is not None:
                verifier.reset()

    # ----------------------------------------------------------------------------------------------
    def _plan_for(self, instruction: str) -> PhasePlan:
        if instruction in self.plans:
            return self.plans[instruction]
        if self.plans:
            raise KeyError(
                f"task {instruction!r} has no plan in policy.phase_plan_path={self.config.phase_plan_path}; "
                f"known instructions: {sorted(self.plans)}"
            )
        return PhasePlan(instruction, (Phase(visual=instruction, tactile=instruction),))

    def _phases(self, tasks: list[str]) -> list[Phase]:
        if self._trackers is None:
            self._trackers = [PhaseTracker(self._plan_for(t)) for t in tasks]
        return [tr.phase for tr in self._trackers]

    def _enqueue(self, batch: dict[str, Tensor]) -> None:
        for key, queue in self._queues.items():
            if key not in batch:
                raise KeyError(f"observation key {key!r} missing from the batch (has {sorted(batch)})")
            while len(queue) < queue.maxlen - 1:  # first step: repeat the observation
                queue.append(batch[key])
            queue.append(batch[key])
        wm = self.world_model
        if wm is not None and wm.tactile_key is not None:
            frame = batch[wm.tactile_key]
            while len(self._tactile) < self._tactile.maxlen - 1:
                self._tactile.append(frame)
            self._tactile.append(frame)

    @property
    def execute_steps(self) -> int:
        """Actions of each steered chunk executed before the next steering step."""
        return self.config.execute_steps or self.sampler.n_action_steps

    def _current(self, history: dict[str, Tensor]) -> dict[str, Tensor]:
        """The latest observation of the policy's inputs, in raw units."""
        return self.codec.unnormalize({k: v[:, -1] for k, v in history.items()})

    def _raw_observation(
        self, history: dict[str, Tensor], tactile: Tensor | None
    ) -> dict[str, Tensor] | None:
        """The current observation in raw units for the world model (tactile: raw frame or window)."""
        wm = self.world_model
        if wm is None or self.config.mode == "base":
            return None
        current = self._current(history)
        raw = {k: current[k] for k in wm.camera_keys if k in current}
        raw[STATE_KEY] = current[STATE_KEY]
        if wm.tactile_key is not None:
            if tactile is None:
                raise KeyError(f"tactile key {wm.tactile_key!r} missing from the batch")
            # A visuo-tactile base policy normalises the tactile image too: undo it for the world model.
            raw[wm.tactile_key] = self.codec.unnormalize({wm.tactile_key: tactile})[wm.tactile_key]
        for key in wm.camera_keys:
            if key not in raw:
                raise KeyError(f"world-model camera {key!r} is not among the policy's inputs")
        return raw

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Tensor], noise: Tensor | None = None) -> Tensor:
        """Steer one chunk. ``batch`` holds normalised observations, stacked (B, n_obs_steps, ...) or not.

        Returns (B, n_action_steps, A) normalised actions.
        """
        history = {k: _as_history(k, v) for k, v in batch.items() if k in self._queues}
        tasks = batch.get("task") or [""] * history[STATE_KEY].shape[0]
        tasks = [tasks] if isinstance(tasks, str) else list(tasks)
        phases = self._phases(tasks)
        tactile = batch.get(self.world_model.tactile_key) if self.world_model is not None else None
        raw = self._raw_observation(history, tactile)
        result = self.steerer(
            history,
            raw,
            visual_texts=[p.visual for p in phases],
            tactile_texts=[p.tactile for p in phases],
            generator=self.generator,
            noise=noise,
        )
        step = self._step
        records = self._after_step(result, raw, phases)
        if self.recording is not None:
            # base mode has no world-model observation: the real frames are the policy's own inputs
            seen = raw if raw is not None else self._current(history)
            self.recording.log(
                result, seen, records, episode=self._resets, episode_step=step, steps=self.execute_steps
            )
        self.last_steering = {"history": history, "raw_observation": raw, "phases": phases, "result": result}
        return result.actions

    def _after_step(
        self, result: SteeringResult, raw: dict[str, Tensor] | None, phases: list[Phase]
    ) -> list[dict]:
        """Phase updates and the trace; returns the step's trace records, one per env."""
        best_visual = result.best_visual()
        vv = self.visual_verifier
        # Tactile-only modes have no imagined scores: their phase switches are judged on the real frame.
        on_real = result.visual_scores is None or self.config.phase_switch_on == "observed"
        observed: list[float | None] = [None] * len(phases)
        if on_real and vv is not None and raw is not None:
            if isinstance(vv, LatentVisualVerifier):  # the real observation through the world model
                # a real observation is scored as a lookahead that stays where it is
                latents = self.world_model.encode(raw)
                observed = [
                    float(
                        vv.score_latents(
                            [{k: v[b : b + 1] for k, v in latents.items()}] * vv.num_chunks, p.visual
                        )[0]
                    )
                    for b, p in enumerate(phases)
                ]
            else:
                frames = raw[self.config.verifier_camera]
                observed = [float(vv.score(frames[b : b + 1], p.visual)[0]) for b, p in enumerate(phases)]
        if result.visual_scores is None:
            best_visual = observed  # the reward these modes report is the real frame's
        switch_on = observed if on_real else best_visual
        if vv is not None and raw is not None and raw[self.config.verifier_camera].shape[0] == 1:
            vv.observe(raw[self.config.verifier_camera][0])
        records = []
        for b, tracker in enumerate(self._trackers):
            record = {
                "step": self._step,
                "env": b,
                "mode": self.config.mode,
                "phase": tracker.index,
                "visual_text": phases[b].visual,
                "tactile_text": phases[b].tactile,
                "chosen": result.chosen[b],
                "visual_reward": best_visual[b],
                "observed_visual_reward": observed[b],
                "visual_scores": None if result.visual_scores is None else result.visual_scores[b].tolist(),
                "tactile_rewards": None
                if result.tactile_rewards is None
                else result.tactile_rewards[b].tolist(),
                "edit_rewards": result.edit_rewards,
                "edit_shift": None if result.edit_shift is None else result.edit_shift[b].tolist(),
                "visual_informative": None
                if result.visual_informative is None
                else result.visual_informative[b],
                "timing_ms": result.timing_ms,
            }
            switched = tracker.update(switch_on[b], self.execute_steps)
            record["phase_switch"] = switched
            if switched and vv is not None and b == 0:
                vv.reset()  # a fresh verifier context per phase
            self.trace.append(record)
            records.append(record)
            if self.config.trace_path:
                with open(self.config.trace_path, "a") as f:
                    f.write(json.dumps(record) + "\n")
        self._step += self.execute_steps
        t = result.timing_ms
        logger.info(
            "vital_steered[%s] chosen=%s total=%.1fms (sampling %.1f, interleaving %.1f, visual %.1f, "
            "tactile %.1f)",
            self.config.mode,
            result.chosen,
            t["total"],
            t["sampling"],
            t["interleaving"],
            t["visual_verification"],
            t["tactile_verification"],
        )
        return records

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor], noise: Tensor | None = None) -> Tensor:
        """One action per env from the current chunk; a new steered chunk when the queue is empty (after
        ``execute_steps`` actions)."""
        batch = {k: v for k, v in batch.items() if k != ACTION}
        self._enqueue(batch)
        if not self._actions:
            stacked = {k: torch.stack(list(q), dim=1) for k, q in self._queues.items()}
            stacked["task"] = batch.get("task")
            if self._tactile:
                frames = list(self._tactile)
                stacked[self.world_model.tactile_key] = (
                    torch.stack(frames, 1) if len(frames) > 1 else frames[0]
                )
            actions = self.predict_action_chunk(stacked, noise=noise)
            self._actions.extend(actions.transpose(0, 1)[: self.execute_steps])
        return self._actions.popleft()

    # ----------------------------------------------------------------------------------------------
    def _save_pretrained(self, save_directory: Path, state_dict=None) -> None:
        """Write the base policy, its processors, world model, verifiers and plans; paths become relative."""
        save_directory = Path(save_directory)
        base_dir = save_directory / BASE_DIR
        self.base.save_pretrained(base_dir)
        for pipeline in (self.base_preprocessor, self.base_postprocessor):
            pipeline.save_pretrained(base_dir)
            pipeline.save_pretrained(save_directory)  # lerobot-eval --policy.path loads these
        updates: dict = {"base_policy_path": BASE_DIR, "base_policy_revision": None, "rerun_path": None}
        for attr, sub, field_name in (
            ("world_model", WM_DIR, "world_model_path"),
            ("visual_verifier", VISUAL_DIR, "visual_verifier_path"),
            ("tactile_verifier", TACTILE_DIR, "tactile_verifier_path"),
            ("tactile_world_model", TACTILE_WM_DIR, "tactile_world_model_path"),
        ):
            component = getattr(self, attr)
            if component is not None and hasattr(component, "save_pretrained"):
                component.save_pretrained(save_directory / sub)
                updates[field_name] = sub
            elif component is not None:
                updates[field_name] = getattr(self.config, field_name)  # a spec string (e.g. a Hub id)
        if self.config.phase_plan_path:
            shutil.copyfile(self.config.phase_plan_path, save_directory / PLAN_FILE)
            updates["phase_plan_path"] = PLAN_FILE
        replace(self.config, **updates)._save_pretrained(save_directory)

    @classmethod
    def from_pretrained(
        cls: builtins.type[T],
        pretrained_name_or_path: str | Path,
        *,
        config: VitalSteeredConfig | None = None,
        revision: str | None = None,
        **kwargs,
    ) -> T:
        """Load a steered policy saved by ``save_pretrained`` (local directory or Hub id)."""
        root = str(pretrained_name_or_path)
        if not os.path.isdir(root):
            root = snapshot_download(repo_id=root, revision=revision)
        if config is None:
            config = PreTrainedConfig.from_pretrained(root)
        saved = {f: getattr(config, f) for f in PATH_FIELDS}
        updates = {f: v for f, v in resolve_component_paths(saved, root).items() if v != saved[f]}
        config = replace(config, **updates) if updates else config
        config.pretrained_path = Path(root)
        policy = cls(config)
        policy.eval()
        return policy
