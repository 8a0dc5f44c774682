"""The learned components and the dynamics interface (paper sections 3.2-3.5).

Each is built from its config section, `VLMPolicy(load_config("smoke").vlm)`, and
round-trips through `save_pretrained(dir)` / `from_pretrained(dir)`.
"""

from vgmr.models.critic import Critic
from vgmr.models.dynamics import ACTIONS, NULL_ACTION, DiffusionDynamics, Dynamics, SimDynamics
from vgmr.models.dynamics_ip2p import InstructPix2PixDynamics
from vgmr.models.prompts import Context, describe_scene, render_prompt, verbalize_feedback
from vgmr.models.trigger import Trigger, balanced_positive_weight, weighted_bce
from vgmr.models.validity import RefusalGate, ValidityModel, action_validity
from vgmr.models.vlm import Proposal, VLMPolicy

__all__ = [
    "ACTIONS", "NULL_ACTION", "Context", "Critic", "DiffusionDynamics", "Dynamics", "InstructPix2PixDynamics",
    "Proposal", "RefusalGate", "SimDynamics", "Trigger", "VLMPolicy", "ValidityModel", "action_validity",
    "balanced_positive_weight", "describe_scene", "render_prompt", "verbalize_feedback", "weighted_bce",
]
