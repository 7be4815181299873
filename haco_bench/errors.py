"""Exceptions of HACo-Bench: each message says what was expected, what came, and the fix."""

from __future__ import annotations


class HacoError(Exception):
    """Base class of every HACo-Bench error."""


class InvalidTaskSpec(HacoError, ValueError):
    """A task TOML spec is missing keys, has unknown keys, or has values out of range."""


class UnknownTask(HacoError, KeyError):
    """A task id or name that is not registered."""

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0]) if self.args else ""


class CorruptDataset(HacoError, ValueError):
    """A dataset on disk that is missing files, unreadable, or inconsistent with its meta."""
