"""Expert demonstrations into LeRobot-v3 datasets (DESIGN §6-§7); mirrors ``haco_bench.eval``.

``runner``: `collect` (parallel, resumable, in attempt order); ``episode``: one recorded
expert episode (`record_episode`, DART-style `ActionNoise`); ``takeover``: a policy drives
and the expert takes over (`record_takeover`, `TakeoverRule`).
"""

from haco_bench.collect.episode import MODES, ActionNoise, record_episode
from haco_bench.collect.runner import LOCK_PATH, STATE_PATH, CollectError, collect
from haco_bench.collect.takeover import TakeoverRule, record_takeover

__all__ = [
    "LOCK_PATH",
    "MODES",
    "STATE_PATH",
    "ActionNoise",
    "CollectError",
    "TakeoverRule",
    "collect",
    "record_episode",
    "record_takeover",
]
