"""Where the task specs and assets live: inside the wheel, or at the repository root."""

from __future__ import annotations

from pathlib import Path

_PKG = Path(__file__).resolve().parent


def _data_dir(name: str) -> Path:
    packaged = _PKG / "_data" / name  # a built wheel maps tasks/ and assets/ here
    if packaged.is_dir():
        return packaged
    return _PKG.parent / name  # source checkout / editable install


def tasks_dir() -> Path:
    """Directory holding one TOML spec per task."""
    return _data_dir("tasks")


def assets_dir() -> Path:
    """Directory of generated meshes and bundled policies."""
    return _data_dir("assets")
