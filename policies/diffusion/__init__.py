"""Diffusion Policy, compact: ``configuration_diffusion`` holds its settings, ``modeling_diffusion`` the model."""

from policies.diffusion.configuration_diffusion import DiffusionConfig, resolve_dp_options
from policies.diffusion.modeling_diffusion import DPModel

__all__ = ["DPModel", "DiffusionConfig", "resolve_dp_options"]
