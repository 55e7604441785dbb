"""The visuo-tactile latent world model: encoders, latent cache, dynamics, decoders, training, metrics."""

from lerobot_vital.world_model.configuration import (
    DecoderConfig,
    DynamicsConfig,
    EncoderConfig,
    VitalWorldModelConfig,
)
from lerobot_vital.world_model.model import MODEL_TYPE, VitalWorldModel, load_world_model

__all__ = [
    "MODEL_TYPE",
    "DecoderConfig",
    "DynamicsConfig",
    "EncoderConfig",
    "VitalWorldModel",
    "VitalWorldModelConfig",
    "load_world_model",
]
