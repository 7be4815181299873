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


class EnvArgumentError(HacoError, ValueError):
    """An env constructor argument of the wrong type or out of range."""


class CorruptDataset(HacoError, ValueError):
    """A dataset on disk that is missing files, unreadable, or inconsistent with its meta."""


class WorkerDied(HacoError, RuntimeError):
    """A worker process of a parallel run ended without returning its result."""


def one_line(err: BaseException, *, with_type: bool = False) -> str:
    """``err``'s message on one line (whitespace collapsed), optionally after its type name;
    the type name alone when the message is empty."""
    text = " ".join(str(err).split())
    if not text:
        return type(err).__name__
    return f"{type(err).__name__}: {text}" if with_type else text


def require_int(
    name: str, value: object, error: type[Exception], *, minimum: int = 1, allow_none: bool = False
) -> None:
    """Raise ``error`` unless ``value`` is an int (not a bool) >= ``minimum`` (1 or 0), or
    None when ``allow_none``."""
    if allow_none and value is None:
        return
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        kind = "a positive" if minimum >= 1 else "a non-negative"
        raise error(f"{name} must be {kind} integer, got {value!r}")
