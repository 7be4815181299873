"""Shared test helpers: the repository on sys.path, headless GL, subprocess environment."""

from __future__ import annotations

import os
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
os.environ.setdefault("MUJOCO_GL", "egl")
if str(REPO) not in sys.path:  # plain `pytest` (not `python -m pytest`) from anywhere
    sys.path.insert(0, str(REPO))

import haco_bench  # noqa: E402, F401  (pins the CPU kernels before a test module loads numpy)


def subprocess_env() -> dict[str, str]:
    """Environment for a child Python that must import haco_bench from this checkout."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(REPO), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    env.setdefault("MUJOCO_GL", "egl")
    return env
