"""lerobot-vital: inference-time steering of LeRobot diffusion policies with vision and touch (ViTaL)."""

__version__ = "0.1.0"
