"""Visual and tactile verifiers: text-conditioned rewards on real and imagined futures.

Visual (``VisualVerifier``: frames (N, 3, H, W) in [0, 1] + text -> (N,) in [0, 1], one batched call):
``vital_progress`` (trained progress reward model, a LeRobot reward type), ``clip`` (open_clip image-text),
``robometer`` (``lerobot.rewards.robometer`` with a sliding context window); ``latent_progress`` (a trained
progress head on the world model's latents, ``LatentVisualVerifier``: it scores the imagined latents
without decoding them).

Tactile (``TactileVerifier``: latent tokens (B, P, D) + text -> cosine (B,), differentiable):
``tactile_alignment`` (trained head into all-MiniLM-L6-v2 space), ``anytouch2_clip`` (AnyTouch 2 + CLIP text).

Load any saved one with :func:`load_visual_verifier` / :func:`load_tactile_verifier`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from lerobot_vital.steering.interfaces import TactileVerifier, VisualVerifier
from lerobot_vital.verifiers.base import PretrainedVerifierMixin, VerifierConfig, read_config_json
from lerobot_vital.verifiers.latent_progress import LatentProgressConfig, LatentProgressVerifier
from lerobot_vital.verifiers.progress import VitalProgressConfig, VitalProgressRewardModel
from lerobot_vital.verifiers.tactile import (
    AnyTouch2ClipConfig,
    AnyTouch2ClipVerifier,
    TactileAlignmentConfig,
    TactileAlignmentVerifier,
)
from lerobot_vital.verifiers.visual import (
    ClipVisualConfig,
    ClipVisualVerifier,
    RobometerVerifierConfig,
    RobometerVisualVerifier,
)

VISUAL_BACKENDS: dict[str, type[PretrainedVerifierMixin]] = {
    "clip": ClipVisualVerifier,
    "robometer": RobometerVisualVerifier,
    "latent_progress": LatentProgressVerifier,
}
TACTILE_BACKENDS: dict[str, type[PretrainedVerifierMixin]] = {
    "tactile_alignment": TactileAlignmentVerifier,
    "anytouch2_clip": AnyTouch2ClipVerifier,
}
PROGRESS_TYPE = "vital_progress"


def _split_spec(spec: str) -> tuple[str, str | None]:
    name, _, arg = spec.partition(":")
    return name, (arg or None)


def load_visual_verifier(
    path_or_spec: str | Path, device: str | None = None, **overrides: Any
) -> VisualVerifier:
    """A visual verifier from a saved directory / Hub repo (dispatch on its ``config.json`` ``type``) or a spec.

    Specs: ``clip`` or ``clip:<model_name>[@<pretrained>]`` (default ViT-B-16 DataComp), ``robometer`` or
    ``robometer:<checkpoint>`` (default ``lerobot/Robometer-4B``). Keyword overrides replace config fields.
    """
    text = str(path_or_spec)
    name, arg = _split_spec(text)
    if not Path(text).exists() and name in ("clip", "robometer"):
        if name == "clip":
            config: VerifierConfig = ClipVisualConfig(**overrides)
            if arg:
                config.model_name, _, pretrained = arg.partition("@")
                config.pretrained = pretrained or None
        else:
            config = RobometerVerifierConfig(**overrides)
            if arg:
                config.pretrained_path = arg
        model = VISUAL_BACKENDS[name](config)
    else:
        kind = read_config_json(text).get("type")
        if kind == PROGRESS_TYPE:
            model = VitalProgressRewardModel.from_pretrained(text)
        elif kind in VISUAL_BACKENDS:
            model = VISUAL_BACKENDS[kind].from_pretrained(text, **overrides)
        else:
            known = sorted([PROGRESS_TYPE, *VISUAL_BACKENDS])
            raise ValueError(f"{text}/config.json: type {kind!r} is not a visual verifier (known: {known})")
    return model.to(device).eval() if device else model.eval()


def load_visual_verifier_on_camera(spec: str, device: str | None = None) -> tuple[VisualVerifier, str]:
    """(verifier, camera) of ``path[@camera]``: :func:`load_visual_verifier` of the path, and the camera given
    or else the one the verifier was trained on (its config's ``image_key``; the front camera without one)."""
    path, _, camera = str(spec).partition("@")
    verifier = load_visual_verifier(path, device)
    return verifier, camera or getattr(verifier.config, "image_key", "observation.images.front")


def load_tactile_verifier(
    path_or_spec: str | Path, device: str | None = None, **overrides: Any
) -> TactileVerifier:
    """A tactile verifier from a saved directory / Hub repo or the spec ``anytouch2_clip[:<model>@<pretrained>]``."""
    text = str(path_or_spec)
    name, arg = _split_spec(text)
    if not Path(text).exists() and name == "anytouch2_clip":
        config = AnyTouch2ClipConfig(**overrides)
        if arg:
            config.clip_model_name, _, pretrained = arg.partition("@")
            config.clip_pretrained = pretrained or None
        model: Any = AnyTouch2ClipVerifier(config)
    else:
        kind = read_config_json(text).get("type")
        if kind not in TACTILE_BACKENDS:
            raise ValueError(
                f"{text}/config.json: type {kind!r} is not a tactile verifier (known: {sorted(TACTILE_BACKENDS)})"
            )
        model = TACTILE_BACKENDS[kind].from_pretrained(text, **overrides)
    return model.to(device).eval() if device else model.eval()


__all__ = [
    "AnyTouch2ClipConfig",
    "AnyTouch2ClipVerifier",
    "ClipVisualConfig",
    "ClipVisualVerifier",
    "LatentProgressConfig",
    "LatentProgressVerifier",
    "RobometerVerifierConfig",
    "RobometerVisualVerifier",
    "TactileAlignmentConfig",
    "TactileAlignmentVerifier",
    "VerifierConfig",
    "VitalProgressConfig",
    "VitalProgressRewardModel",
    "load_tactile_verifier",
    "load_visual_verifier",
    "load_visual_verifier_on_camera",
]
