"""ACT, compact: ``configuration_act`` holds its settings, ``modeling_act`` the model."""

from policies.act.configuration_act import ACTConfig, check_act_options
from policies.act.modeling_act import ACTModel

__all__ = ["ACTConfig", "ACTModel", "check_act_options"]
