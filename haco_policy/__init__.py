"""Policies for HACo-Bench: the policy interface and loader (the HACo model comes later)."""

from haco_policy.api import Policy, PolicyLoadError, load_policy

__all__ = ["Policy", "PolicyLoadError", "load_policy"]
