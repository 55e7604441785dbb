"""One steering step for every mode: candidates -> world model -> verifiers -> selection -> editing.

All the paper's methods share this code path and differ only in which stages run:

============== ============ ================= ================= =============================
mode           candidates   visual stage      tactile stage     choice
============== ============ ================= ================= =============================
base           1            -                 -                 the base sample
visual_look.   N            score at H        -                 argmax visual
tactile_samp.  N            -                 reward at h       argmax tactile
tactile_guid.  1            -                 guided, all steps the guided sample
naive_fusion   N            score at H        reward at h       argmax of the min-max sum
vital          N            score at H        edit last K steps argmax visual, then edited
============== ============ ================= ================= =============================
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import torch
from torch import Tensor

from .codec import PolicyCodec
from .editing import edit_actions, guided_denoise, make_edit_scheduler
from .interfaces import (
    STATE_KEY,
    Latents,
    LatentVisualVerifier,
    LatentWorldModel,
    TactileVerifier,
    VisualVerifier,
)
from .sampling import DiffusionSampler, gather_candidates, normalize_across_candidates, select_best
from .timing import StageTimer

MODES = ("base", "visual_lookahead", "tactile_sampling", "tactile_guidance", "naive_fusion", "vital")
VISUAL_MODES = ("visual_lookahead", "naive_fusion", "vital")
TACTILE_MODES = ("tactile_sampling", "tactile_guidance", "naive_fusion", "vital")


@dataclass
class SteeringResult:
    """Output of one steering step for B environments."""

    actions: Tensor  # (B, n_action_steps, A) normalised, ready for the base postprocessor
    chosen: list[int]  # index of the chosen candidate per env
    visual_scores: Tensor | None = None  # (B, N) in [0, 1]
    tactile_rewards: Tensor | None = None  # (B, N) cosines at horizon h
    edit_rewards: list[float] = field(default_factory=list)  # tactile reward of x0 at each guided step
    anchor: Tensor | None = None  # (B, T, A) the chosen candidate's whole horizon, before any edit
    #: per env, whether the visual scores spread by at least ``min_visual_spread`` (and so steered)
    visual_informative: list[bool] | None = None
    candidates: Tensor | None = None  # (B * N, T, A) every sampled candidate's whole horizon
    #: ViTaL's editing strength: per env and action dimension, the mean |edited - anchor| over the executed
    #: actions (normalised units; 0 where the row was not edited)
    edit_shift: Tensor | None = None  # (B, A)
    #: visual modes: every candidate's imagined latents at the end of the lookahead (B * N rows), what the
    #: verifier scored after decoding (its first draw where the later chunks are drawn several times)
    imagined: Latents | None = None
    timing_ms: dict[str, float] = field(default_factory=dict)

    def apply_edit(self, executed: Tensor, rewards: list[float]) -> None:
        """Execute ``executed`` (B, n_action_steps, A), the edited anchor, instead of the anchor's actions:
        records the edit's rewards and its strength (``edit_shift``) against the actions it replaces."""
        self.edit_shift = (executed - self.actions).abs().mean(dim=1)
        self.actions, self.edit_rewards = executed, rewards

    def best_visual(self) -> list[float | None]:
        if self.visual_scores is None:
            return [None] * len(self.chosen)
        return [float(self.visual_scores[b, i]) for b, i in enumerate(self.chosen)]


def tactile_reward(verifier: TactileVerifier, latent: Tensor, texts: Sequence[str]) -> Tensor:
    """Cosine of each row's tactile embedding with its own phrase. latent (M, P, D), len(texts) == M."""
    emb = verifier.embed_tactile(latent)  # (M, E)
    table = {t: verifier.embed_text(t) for t in dict.fromkeys(texts)}
    txt = torch.stack([table[t] for t in texts]).to(device=emb.device, dtype=emb.dtype)
    return torch.nn.functional.cosine_similarity(emb, txt, dim=-1)


def align_draws(imagined: list[Latents]) -> list[Latents]:
    """The latents after each chunk of a lookahead (:meth:`Steerer.lookahead`), every chunk with the final
    chunk's rows: a chunk before the later chunks' draws is repeated for each of them."""
    rows = imagined[-1][STATE_KEY].shape[0]
    return [{k: v.repeat_interleave(rows // v.shape[0], dim=0) for k, v in z.items()} for z in imagined]


def _repeat(latents: Latents, n: int) -> Latents:
    return {k: v.repeat_interleave(n, dim=0) for k, v in latents.items()}


#: how the policy's later chunks of the lookahead draw their noise: ``independent`` per candidate, or
#: ``shared`` by the candidates of an env (common random numbers: the candidates' imagined futures then
#: differ by their first chunks, not by the later chunks' noise draws)
LOOKAHEAD_NOISE = ("independent", "shared")
#: where the lookahead's later chunks come from: ``requery`` the policy on the world model's decoded
#: imagined frames (the paper), or ``planned``: the rest of each candidate's own sampled horizon, while it
#: lasts (a 16-action horizon executing 8 plans a second chunk), the policy being queried only after it
LOOKAHEAD_ACTIONS = ("requery", "planned")


class Steerer:
    """Runs a steering mode over a frozen diffusion policy. Holds no LeRobot I/O and no episode state."""

    def __init__(
        self,
        sampler: DiffusionSampler,
        codec: PolicyCodec,
        mode: str = "vital",
        world_model: LatentWorldModel | None = None,
        visual_verifier: VisualVerifier | None = None,
        tactile_verifier: TactileVerifier | None = None,
        num_candidates: int = 10,
        lookahead_horizon: int = 16,
        edit_steps: int = 4,
        guidance_scale: float = 10.0,
        guidance_steps: int = 4,
        verifier_camera: str = "observation.images.front",
        min_visual_spread: float = 0.0,
        lookahead_noise: str = "independent",
        lookahead_actions: str = "requery",
        lookahead_draws: int = 1,
        noise_scale: float = 1.0,
        tactile_world_model: LatentWorldModel | None = None,
    ) -> None:
        if mode not in MODES:
            raise ValueError(f"mode={mode!r} is not one of {MODES}")
        self.sampler, self.codec, self.mode = sampler, codec, mode
        self.world_model, self.visual_verifier, self.tactile_verifier = (
            world_model,
            visual_verifier,
            tactile_verifier,
        )
        #: the world model whose one-block tactile prediction the tactile stage reads (and the edit
        #: differentiates): ``world_model`` unless another is given
        self.tactile_world_model = tactile_world_model or world_model
        self.num_candidates = 1 if mode in ("base", "tactile_guidance") else num_candidates
        self.lookahead_horizon = lookahead_horizon
        self.edit_steps = edit_steps
        self.guidance_scale = guidance_scale
        self.verifier_camera = verifier_camera
        if min_visual_spread < 0:
            raise ValueError(f"min_visual_spread must be >= 0, got {min_visual_spread}")
        self.min_visual_spread = min_visual_spread
        if lookahead_noise not in LOOKAHEAD_NOISE:
            raise ValueError(f"lookahead_noise={lookahead_noise!r} is not one of {LOOKAHEAD_NOISE}")
        self.lookahead_noise = lookahead_noise
        if lookahead_actions not in LOOKAHEAD_ACTIONS:
            raise ValueError(f"lookahead_actions={lookahead_actions!r} is not one of {LOOKAHEAD_ACTIONS}")
        self.lookahead_actions = lookahead_actions
        if lookahead_draws < 1:
            raise ValueError(f"lookahead_draws must be >= 1, got {lookahead_draws}")
        self.lookahead_draws = lookahead_draws
        if not noise_scale > 0:
            raise ValueError(f"noise_scale must be > 0, got {noise_scale}")
        #: standard deviation of the initial noise a steering step draws its chunks from (not the
        #: lookahead's later chunks nor the edit's)
        self.noise_scale = float(noise_scale)
        self.h = sampler.n_action_steps
        self.scheduler = make_edit_scheduler(
            dict(sampler.model.noise_scheduler.config), sampler.num_inference_steps
        )
        num_steps = len(self.scheduler.timesteps)
        if mode == "tactile_guidance" and not 0 <= guidance_steps <= num_steps:
            raise ValueError(
                f"guidance_steps={guidance_steps} must be in [0, num_inference_steps={num_steps}]"
            )
        self.guidance_steps = guidance_steps or num_steps

    # ----------------------------------------------------------------------------------------------
    def _unet_fn(self, global_cond: Tensor):
        return lambda x, t: self.sampler.unet(x, t, global_cond)

    def _tactile_reward_fn(self, latents: Latents, texts: Sequence[str]):
        """r(x0) = R_tau(tactile_world_model.step(z_t, unnormalise(executed(x0)))[tactile]); differentiable
        in x0. latents: the observation encoded by the tactile world model (:meth:`_tactile_latents`)."""
        wm = self.tactile_world_model
        key = wm.tactile_key

        def reward_fn(x0: Tensor) -> Tensor:
            z = {k: v.clone() for k, v in latents.items()}  # normal tensors, usable under autograd
            raw = self.codec.unnormalize_action(self.sampler.executed(x0))
            z_next = wm.step(z, raw)
            return tactile_reward(self.tactile_verifier, z_next[key], texts)

        return reward_fn

    def _tactile_latents(self, raw_observation: dict[str, Tensor], latents: Latents | None = None) -> Latents:
        """The observation as the tactile world model encodes it (``latents``, the world model's encoding,
        when it is the world model)."""
        if latents is not None and self.tactile_world_model is self.world_model:
            return latents
        return self.tactile_world_model.encode(raw_observation)

    def _predicted_touch(self, first: Tensor, imagined: list[Latents], tactile_latents: Latents, n: int):
        """Each candidate's predicted tactile latent after its executed chunk (B * N, P, D): the lookahead's
        first chunk, or, with a separate tactile world model, that model's one-block prediction."""
        wm = self.tactile_world_model
        if wm is self.world_model:
            return imagined[0][wm.tactile_key]
        raw = self.codec.unnormalize_action(self.sampler.executed(first))
        return wm.step(_repeat(tactile_latents, n), raw)[wm.tactile_key]

    def _score_visual(self, imagined: list[Latents], texts: Sequence[str], n: int) -> Tensor:
        """Score n candidates per env of the (B * n) imagined lookaheads (the latents after each chunk): the
        verifier camera of the final latents decoded, or, for a verifier that reads latents, the latents
        themselves (no decoding; an earlier chunk's rows repeated for the later chunks' draws)."""
        verifier, final = self.visual_verifier, imagined[-1]
        if isinstance(verifier, LatentVisualVerifier):
            steps = align_draws(imagined)
            scores = [
                verifier.score_latents(
                    [{k: v[b * n : (b + 1) * n] for k, v in z.items()} for z in steps], text
                )
                for b, text in enumerate(texts)
            ]
        else:
            frames = self.world_model.decode(final, keys=[self.verifier_camera])[self.verifier_camera]
            scores = [verifier.score(frames[b * n : (b + 1) * n], text) for b, text in enumerate(texts)]
        return torch.stack(scores).float()  # (B, n)

    def _imagine(
        self,
        history: dict[str, Tensor],
        latents: Latents,
        global_cond: Tensor,
        noise: Tensor,
        num_chunks: int,
        timer: StageTimer,
        generator: torch.Generator | None,
    ) -> tuple[Tensor, list[Latents]]:
        """Sample N candidates per env and roll them out (:meth:`lookahead`) for ``num_chunks`` chunks.
        Returns the sampled horizons (B * N, T, A) and the imagined latents after each chunk."""
        n = self.num_candidates
        with timer.stage("sampling"):
            first = self.sampler.sample(global_cond.repeat_interleave(n, dim=0), noise, generator)
        if self.world_model is None or num_chunks == 0:
            return first, []
        with timer.stage("interleaving"):
            return first, self.lookahead(first, history, latents, num_chunks, generator)

    @torch.no_grad()
    def lookahead(
        self,
        first: Tensor,
        history: dict[str, Tensor],
        latents: Latents,
        num_chunks: int,
        generator: torch.Generator | None = None,
    ) -> list[Latents]:
        """Interleave world model and policy over the candidates' lookahead: their executed chunks, then
        ``num_chunks - 1`` later chunks, queried from the policy on the decoded imagined frames (or taken
        from the candidates' own horizons where ``lookahead_actions`` is ``planned``), each drawn
        ``lookahead_draws`` times.

        first: (B * N, T, A) normalised candidate horizons, N = ``num_candidates`` per env; history:
        key -> (B, n_obs, ...) normalised policy inputs; latents: the encoded real observations (B, ...).
        Returns the imagined latents after each chunk: B * N rows after the first, B * N *
        lookahead_draws after the later ones (ordered env, candidate, draw).
        """
        n = self.num_candidates
        z = _repeat(latents, n)
        hist = {k: v.repeat_interleave(n, dim=0) for k, v in history.items()}
        imagined, chunk, plans = [], self.sampler.executed(first), first
        m = self.num_draws(num_chunks)
        for j in range(num_chunks):
            # each candidate's later chunks are drawn m times: rows (env, candidate, draw)
            if j == 1 and m > 1:
                z, plans = _repeat(z, m), first.repeat_interleave(m, dim=0)
                hist = {k: v.repeat_interleave(m, dim=0) for k, v in hist.items()}
            if j > 0:
                # drawn whatever the chunk's source, so the option moves none of an episode's other draws
                fresh = self.sampler.randn(first.shape[0] * m, generator, first.device, first.dtype)
                if self.lookahead_noise == "shared":  # an env's candidates share its m draws
                    fresh = fresh.unflatten(0, (-1, n, m))[:, :1].expand(-1, n, -1, -1, -1).flatten(0, 2)
                chunk = self._planned_chunk(plans, j)
                if chunk is None:
                    decoded = self.world_model.decode(z, keys=self.sampler.image_keys)
                    obs = self.codec.normalize({**decoded, STATE_KEY: z[STATE_KEY]})
                    hist = {k: torch.cat([hist[k][:, 1:], obs[k].unsqueeze(1)], dim=1) for k in hist}
                    cond = self.sampler.global_cond(hist)
                    chunk = self.sampler.executed(self.sampler.sample(cond, fresh, generator))
            z = self.world_model.step(z, self.codec.unnormalize_action(chunk))
            imagined.append(z)
        return imagined

    def num_draws(self, num_chunks: int) -> int:
        """How many times each candidate's later lookahead chunks are drawn (1 without later chunks)."""
        return self.lookahead_draws if num_chunks > 1 else 1

    def _planned_chunk(self, first: Tensor, j: int) -> Tensor | None:
        """The ``j``-th chunk of the candidates' own horizons (``planned`` lookahead), None where the
        policy is queried instead (``requery``, or past the end of the sampled horizon)."""
        lo = self.sampler.start + j * self.h
        if self.lookahead_actions != "planned" or lo + self.h > first.shape[1]:
            return None
        return first[:, lo : lo + self.h]

    # ----------------------------------------------------------------------------------------------
    @torch.no_grad()
    def __call__(
        self,
        history: dict[str, Tensor],
        raw_observation: dict[str, Tensor] | None,
        visual_texts: Sequence[str],
        tactile_texts: Sequence[str],
        generator: torch.Generator | None = None,
        noise: Tensor | None = None,
    ) -> SteeringResult:
        """One steering step.

        history: normalised policy inputs key -> (B, n_obs_steps, ...); raw_observation: the current raw
        observation for the world model (images in [0, 1], tactile possibly a window, raw state);
        noise: optional (B * N, T, A) initial noise (otherwise drawn from ``generator``).
        """
        timer = StageTimer(next(iter(history.values())).device)
        with timer.stage("total"):
            result = self._run(history, raw_observation, visual_texts, tactile_texts, generator, noise, timer)
        result.timing_ms = timer.as_ms()
        return result

    def _run(self, history, raw_observation, visual_texts, tactile_texts, generator, noise, timer):
        ref = history[STATE_KEY]
        batch, n, mode = ref.shape[0], self.num_candidates, self.mode
        if noise is None:
            noise = self.sampler.randn(batch * n, generator, ref.device, ref.dtype) * self.noise_scale
        global_cond = self.sampler.global_cond(history)
        sel = self.sampler.executed

        if mode == "base":
            with timer.stage("sampling"):
                actions = self.sampler.sample(global_cond, noise, generator)
            return SteeringResult(actions=sel(actions), chosen=[0] * batch)

        # without a visual lookahead, a separate tactile world model does all the imagining: the world model
        # is idle (tactile sampling steps the world model one block only when it is also the tactile one)
        world_model_runs = mode in VISUAL_MODES or self.tactile_world_model is self.world_model
        with timer.stage("encode"):
            latents = self.world_model.encode(raw_observation) if world_model_runs else None
            # the tactile stage's encoding; only a mode with one reads it
            tactile_latents = (
                self._tactile_latents(raw_observation, latents) if mode in TACTILE_MODES else None
            )

        if mode == "tactile_guidance":
            unet_fn, timesteps = self._unet_fn(global_cond), self.scheduler.timesteps
            split = len(timesteps) - self.guidance_steps
            sample = noise * self.scheduler.init_noise_sigma
            with timer.stage("sampling"):
                sample, _ = guided_denoise(self.scheduler, unet_fn, sample, timesteps[:split])
            with timer.stage("tactile_verification"):
                reward_fn = self._tactile_reward_fn(tactile_latents, tactile_texts)
                actions, rewards = guided_denoise(
                    self.scheduler, unet_fn, sample, timesteps[split:], reward_fn, self.guidance_scale
                )
            return SteeringResult(actions=sel(actions), chosen=[0] * batch, edit_rewards=rewards)

        num_chunks = self.lookahead_horizon // self.h if mode in VISUAL_MODES else int(world_model_runs)
        first, imagined = self._imagine(history, latents, global_cond, noise, num_chunks, timer, generator)

        visual_scores = tactile_scores = final = None
        if mode in VISUAL_MODES:
            m = self.num_draws(num_chunks)
            with timer.stage("visual_verification"):  # a candidate's score: the mean over its draws
                visual_scores = self._score_visual(imagined, visual_texts, n * m).view(batch, n, m).mean(-1)
            final = {k: v.unflatten(0, (-1, m))[:, 0] for k, v in imagined[-1].items()}  # the first draws
        if mode in ("tactile_sampling", "naive_fusion"):
            with timer.stage("tactile_verification"):
                texts = [t for t in tactile_texts for _ in range(n)]
                lat = self._predicted_touch(first, imagined, tactile_latents, n)
                tactile_scores = tactile_reward(self.tactile_verifier, lat, texts).view(batch, n)

        informative = None
        if visual_scores is not None:
            spread = visual_scores.max(dim=1).values - visual_scores.min(dim=1).values
            informative = spread >= self.min_visual_spread  # (B,), all true when the threshold is 0
        if mode == "visual_lookahead" or mode == "vital":
            # an uninformative row keeps the first sample: a plain base-policy chunk (ViTaL does not edit it)
            scores = torch.where(informative[:, None], visual_scores, torch.zeros_like(visual_scores))
        elif mode == "tactile_sampling":
            scores = tactile_scores
        else:  # naive_fusion; an uninformative visual row leaves the ranking to touch
            visual_term = normalize_across_candidates(visual_scores) * informative[:, None]
            scores = visual_term + normalize_across_candidates(tactile_scores)
        best = select_best(scores)
        anchor = gather_candidates(first, best, n)  # (B, T, A)
        result = SteeringResult(
            actions=sel(anchor),
            chosen=best.tolist(),
            visual_scores=visual_scores,
            tactile_rewards=tactile_scores,
            anchor=anchor,
            candidates=first,
            visual_informative=None if informative is None else informative.tolist(),
            imagined=final,
        )
        # the edit refines a selected mode: a row that selected nothing keeps its plain base chunk, and a
        # step where no row selected anything runs no edit at all
        if mode == "vital" and bool(informative.any()):
            with timer.stage("tactile_verification"):
                edited, rewards = self._edit(anchor, global_cond, tactile_latents, tactile_texts, generator)
            edited = torch.where(informative[:, None, None], edited, anchor)
            result.apply_edit(sel(edited), rewards)
        return result

    def _edit(
        self, anchor, global_cond, latents, tactile_texts, generator, edit_steps=None, guidance_scale=None
    ):
        noise = torch.randn(
            anchor.shape,
            generator=generator,
            dtype=anchor.dtype,
            device=generator.device if generator is not None else anchor.device,
        ).to(anchor.device)
        return edit_actions(
            self.scheduler,
            self._unet_fn(global_cond),
            anchor,
            self.edit_steps if edit_steps is None else edit_steps,
            noise,
            self._tactile_reward_fn(latents, tactile_texts),
            self.guidance_scale if guidance_scale is None else guidance_scale,
        )

    @torch.no_grad()
    def edit(
        self,
        anchor: Tensor,
        history: dict[str, Tensor],
        raw_observation: dict[str, Tensor],
        tactile_texts: Sequence[str],
        generator: torch.Generator | None = None,
        edit_steps: int | None = None,
        guidance_scale: float | None = None,
    ) -> tuple[Tensor, list[float]]:
        """The tactile stage alone: edit ``anchor`` (B, T, A) for the observation, with this steerer's K and
        lambda unless given. Returns the edited horizon (B, T, A) and the per-step edit rewards."""
        if self.world_model is None or self.tactile_verifier is None:
            raise ValueError("Steerer.edit needs a world model and a tactile verifier")
        latents = self._tactile_latents(raw_observation)
        global_cond = self.sampler.global_cond(history)
        return self._edit(anchor, global_cond, latents, tactile_texts, generator, edit_steps, guidance_scale)
