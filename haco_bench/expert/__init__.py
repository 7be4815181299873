"""Scripted operator motions (the force-blind plans of DESIGN §6 build on these)."""

from haco_bench.expert.motions import bottle_wrap, cap_press_turn, cap_scissor_lift, hold_action

__all__ = ["bottle_wrap", "cap_press_turn", "cap_scissor_lift", "hold_action"]
