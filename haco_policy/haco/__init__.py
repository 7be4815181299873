"""HACo (paper, Method): haptic encoder, CGM, CIS, flow-matching DiT with real-time chunking.

``load(dir)`` gives a :class:`HacoPolicy`; ``haco_policy.train.train`` makes checkpoints.
"""

from haco_policy.haco.checkpoint import load, read_config, save
from haco_policy.haco.config import ABLATIONS, HacoConfig
from haco_policy.haco.model import HacoModel
from haco_policy.haco.policy import HacoPolicy

__all__ = ["ABLATIONS", "HacoConfig", "HacoModel", "HacoPolicy", "load", "read_config", "save"]
