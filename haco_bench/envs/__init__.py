"""Gymnasium environments."""

from haco_bench.envs.base import HACoEnv

__all__ = ["HACoEnv"]
