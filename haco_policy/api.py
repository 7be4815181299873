"""The policy interface and loader, re-exported from haco_bench's public contract
(``haco_bench.policies``) for code that imports them from the policy package."""

from haco_bench.policies import (
    CHECKPOINT_LOADERS,
    Policy,
    PolicyLoadError,
    checkpoint_config,
    load_policy,
    policy_checksum,
)

__all__ = [
    "CHECKPOINT_LOADERS",
    "Policy",
    "PolicyLoadError",
    "checkpoint_config",
    "load_policy",
    "policy_checksum",
]
