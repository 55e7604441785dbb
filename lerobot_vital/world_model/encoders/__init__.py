"""Observation encoders behind one interface (:class:`ObservationEncoder`)."""

from lerobot_vital.world_model.configuration import EncoderConfig
from lerobot_vital.world_model.encoders.anytouch2 import (
    AnyTouch2Encoder,
    AnyTouch2Model,
    load_anytouch2_state_dict,
)
from lerobot_vital.world_model.encoders.base import ObservationEncoder
from lerobot_vital.world_model.encoders.dinov3 import DINOv3Encoder
from lerobot_vital.world_model.encoders.trainable import TrainableConvEncoder


def make_encoder(config: EncoderConfig) -> ObservationEncoder:
    """Build the encoder named by ``config.type``."""
    if config.type == "trainable":
        return TrainableConvEncoder(config)
    if config.type == "dinov3":
        return DINOv3Encoder(config)
    if config.type == "anytouch2":
        return AnyTouch2Encoder(config)
    raise ValueError(f"unknown encoder type {config.type!r}")


__all__ = [
    "AnyTouch2Encoder",
    "AnyTouch2Model",
    "DINOv3Encoder",
    "ObservationEncoder",
    "TrainableConvEncoder",
    "load_anytouch2_state_dict",
    "make_encoder",
]
