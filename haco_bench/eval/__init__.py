"""Evaluation: seeded parallel rollouts, metrics, result files, leaderboard (DESIGN §9)."""

from haco_bench.eval.episode import POLICY_ERROR, EpisodeJob, run_episode
from haco_bench.eval.metrics import wilson_interval
from haco_bench.eval.runner import EvalError, evaluate
from haco_bench.eval.schema import SCHEMA, SCHEMA_VERSION, ResultError, load_result

__all__ = [
    "POLICY_ERROR", "SCHEMA", "SCHEMA_VERSION", "EpisodeJob", "EvalError", "ResultError",
    "evaluate", "load_result", "run_episode", "wilson_interval",
]  # fmt: skip
