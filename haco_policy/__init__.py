"""Policies for HACo-Bench: the HACo model in `haco_policy.haco`, its trainer in
`haco_policy.train`; the policy interface and loader (`haco_bench.policies`) re-exported."""

from haco_bench.policies import Policy, PolicyLoadError, load_policy

__all__ = ["Policy", "PolicyLoadError", "load_policy"]
