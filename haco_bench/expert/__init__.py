"""Scripted operator motions and the compliance regulation layer (DESIGN §6)."""

from haco_bench.expert.compliance import (
    ArmAdmittance,
    ComplianceLayer,
    ComplianceParams,
    FingertipForceQP,
)
from haco_bench.expert.motions import hold_action
from haco_bench.expert.operator import ScriptedOperator
from haco_bench.expert.plans import PLANS, scripted_plan

__all__ = [
    "ArmAdmittance",
    "ComplianceLayer",
    "ComplianceParams",
    "FingertipForceQP",
    "PLANS",
    "ScriptedOperator",
    "hold_action",
    "scripted_plan",
]
