from .configuration_vital_steered import VitalSteeredConfig
from .modeling_vital_steered import VitalSteeredPolicy
from .processor_vital_steered import make_vital_steered_pre_post_processors

__all__ = ["VitalSteeredConfig", "VitalSteeredPolicy", "make_vital_steered_pre_post_processors"]
