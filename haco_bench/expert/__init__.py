"""Scripted operator motions and the compliance regulation layer (DESIGN §6)."""

from haco_bench.expert.compliance import (
    ArmAdmittance,
    ComplianceLayer,
    ComplianceParams,
    FingertipForceQP,
)
from haco_bench.expert.motions import bottle_wrap, cap_press_turn, cap_scissor_lift, hold_action

__all__ = [
    "ArmAdmittance",
    "ComplianceLayer",
    "ComplianceParams",
    "FingertipForceQP",
    "bottle_wrap",
    "cap_press_turn",
    "cap_scissor_lift",
    "hold_action",
]
