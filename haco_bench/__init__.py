"""HACo-Bench: force-aware bimanual dexterous manipulation tasks for Gymnasium.

``import haco_bench`` registers the ``HACo/*`` environments (Gymnasium 1.x idiom:
``gymnasium.register_envs(haco_bench)``); nothing is built until ``gymnasium.make``.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # headless rendering unless the user chose

from haco_bench.registration import register_all, registered_tasks  # noqa: E402

__version__ = "0.1.0"
__all__ = ["__version__", "register_all", "registered_tasks"]

register_all()
