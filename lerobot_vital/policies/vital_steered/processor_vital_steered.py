"""Processors of the steered policy: the base diffusion policy's own pipelines, reused unchanged."""

from __future__ import annotations

from typing import Any

import torch
from lerobot.processor import PolicyAction, PolicyProcessorPipeline
from lerobot.processor.converters import (
    batch_to_transition,
    policy_action_to_transition,
    transition_to_batch,
    transition_to_policy_action,
)
from lerobot.utils.constants import POLICY_POSTPROCESSOR_DEFAULT_NAME, POLICY_PREPROCESSOR_DEFAULT_NAME

from .configuration_vital_steered import VitalSteeredConfig


def load_base_processors(
    path: str, revision: str | None = None, device: str | None = None
) -> tuple[
    PolicyProcessorPipeline[dict[str, Any], dict[str, Any]],
    PolicyProcessorPipeline[PolicyAction, PolicyAction],
]:
    """Load the pre/post-processor pipelines saved next to a base policy, moved to ``device``."""
    overrides = {"device_processor": {"device": device}} if device else {}
    try:
        pre = PolicyProcessorPipeline.from_pretrained(
            path,
            config_filename=f"{POLICY_PREPROCESSOR_DEFAULT_NAME}.json",
            overrides=overrides,
            to_transition=batch_to_transition,
            to_output=transition_to_batch,
            revision=revision,
        )
        post = PolicyProcessorPipeline.from_pretrained(
            path,
            config_filename=f"{POLICY_POSTPROCESSOR_DEFAULT_NAME}.json",
            overrides={},
            to_transition=policy_action_to_transition,
            to_output=transition_to_policy_action,
            revision=revision,
        )
    except FileNotFoundError as err:
        raise FileNotFoundError(
            f"policy.base_policy_path={path!r}: processor files ({POLICY_PREPROCESSOR_DEFAULT_NAME}.json, "
            f"{POLICY_POSTPROCESSOR_DEFAULT_NAME}.json) not found; save the base policy with its processors"
        ) from err
    return pre, post


def make_vital_steered_pre_post_processors(
    config: VitalSteeredConfig,
    dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None,
) -> tuple[
    PolicyProcessorPipeline[dict[str, Any], dict[str, Any]],
    PolicyProcessorPipeline[PolicyAction, PolicyAction],
]:
    """The base policy's processors (normalise inputs, unnormalise actions) on the configured device.

    ``dataset_stats`` is ignored: the steered policy must see exactly what the base policy was trained on.
    """
    if not config.base_policy_path:
        raise ValueError("policy.base_policy_path is required to build the vital_steered processors")
    return load_base_processors(config.base_policy_path, config.base_policy_revision, config.device)
