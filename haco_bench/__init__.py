"""HACo-Bench: force-aware bimanual dexterous manipulation tasks for Gymnasium.

``import haco_bench`` registers the ``HACo/*`` environments (Gymnasium 1.x idiom:
``gymnasium.register_envs(haco_bench)``); nothing is built until ``gymnasium.make``.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # headless rendering unless the user chose
# Mesa's llvmpipe rasteriser: one thread renders 3 x 128^2 views faster than its default
# thread pool (4.8 vs 7.0 ms on 2 cores) and leaves the other core to a second worker.
os.environ.setdefault("LP_NUM_THREADS", "1")

from haco_bench.kernels import pin_kernels  # noqa: E402  (stdlib only: before numpy loads)

pin_kernels()  # the same CPU kernels on every AVX2 machine, so seeded rows travel

from haco_bench.registration import register_all, registered_tasks  # noqa: E402

__version__ = "0.1.0"
__all__ = ["__version__", "register_all", "registered_tasks"]

register_all()
