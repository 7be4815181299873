"""Policies for HACo-Bench: the policy interface and loader; the HACo model in `haco_policy.haco`."""

from haco_policy.api import Policy, PolicyLoadError, load_policy

__all__ = ["Policy", "PolicyLoadError", "load_policy"]
