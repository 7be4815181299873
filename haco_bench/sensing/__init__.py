"""Haptic sensing: fingertip wrench, pad deformation maps, joint torques, histories."""

from haco_bench.sensing.haptics import (
    PadContacts,
    Pads,
    deformation_map,
    deformation_maps,
    fingertip_wrench,
    pad_contacts,
)
from haco_bench.sensing.history import History
from haco_bench.sensing.torque import hand_joint_torques

__all__ = [
    "History",
    "PadContacts",
    "Pads",
    "deformation_map",
    "deformation_maps",
    "fingertip_wrench",
    "hand_joint_torques",
    "pad_contacts",
]
