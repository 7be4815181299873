"""What made a result: code version, package versions, machine, date (collect and evaluate).

``sources_sha256`` hashes source files by what of them can change a result.
``cpu_model()``, ``versions()`` and ``kernels.state()`` (the CPU kernels the numeric
libraries were held to) are facts of the running process; ``git()`` reads the
checkout haco_bench is imported from (nulls when it is installed from a wheel).
"""

from __future__ import annotations

import ast
import datetime
import hashlib
import importlib.metadata
import json
import os
import platform
import subprocess
import tomllib
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from haco_bench import kernels

VERSIONED = ("haco-bench", "mujoco", "gymnasium", "numpy", "pyarrow", "torch")


def source_root() -> Path:
    """The directory holding the haco_bench package (a checkout's root when run from one)."""
    import haco_bench

    return Path(haco_bench.__file__).resolve().parent.parent


def git(src: Path | None = None) -> dict[str, Any]:
    """sha and dirty flag of the checkout ``src`` (nulls when it is not a git checkout)."""
    src = source_root() if src is None else src
    if not (src / ".git").exists():
        return {"sha": None, "dirty": None}
    try:
        run = lambda *a: subprocess.run(  # noqa: E731
            ["git", "--no-optional-locks", "-C", str(src), *a],
            capture_output=True,
            text=True,
            timeout=20,
            check=True,
        ).stdout.strip()
        sha = run("rev-parse", "HEAD")
        dirty = bool(run("status", "--porcelain", "--untracked-files=no"))
    except (OSError, subprocess.SubprocessError):
        return {"sha": None, "dirty": None}
    return {"sha": sha or None, "dirty": dirty}


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def versions() -> dict[str, str | None]:
    out: dict[str, str | None] = {"python": platform.python_version()}
    for dist in VERSIONED:
        try:
            out[dist] = importlib.metadata.version(dist)
        except importlib.metadata.PackageNotFoundError:
            out[dist] = None
    return out


def utc_now() -> str:
    return datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")


def base(tool: str, command: list[str]) -> dict[str, Any]:
    """The fields every provenance record has: tool, git, versions, machine, date, command."""
    return {
        "tool": tool,
        "git": git(),
        "versions": versions(),
        "platform": platform.platform(),
        "cpu": cpu_model(),
        "cpu_count": os.cpu_count(),
        "kernels": kernels.state(),
        "date": utc_now(),
        "command": list(command),
    }


def sources_sha256(files: Iterable[tuple[str, Path]]) -> str:
    """sha256 over (name, file) pairs, each file as `source_digest`: the code's identity for
    reproduce's cells and the leaderboard's rows, blind to comments, docstrings, layout."""
    h = hashlib.sha256()
    for name, f in files:
        h.update(name.encode() + b"\0" + source_digest(f))
    return "sha256:" + h.hexdigest()


def source_digest(path: Path) -> bytes:
    """What of a source file can change a result: a module's syntax tree without its
    string statements (docstrings; comments and layout are not in the tree), a TOML
    file's parsed content. The tree's form follows the Python version, so another
    interpreter makes other hashes."""
    text = path.read_bytes()
    if path.suffix == ".toml":
        return json.dumps(tomllib.loads(text.decode()), sort_keys=True, default=str).encode()
    tree = ast.parse(text, filename=str(path))
    for node in ast.walk(tree):
        for field in ("body", "orelse", "finalbody"):
            body = getattr(node, field, None)
            if isinstance(body, list) and body and isinstance(body[0], ast.stmt):
                kept = [s for s in body if not _is_string_statement(s)]
                setattr(node, field, kept or [ast.Pass()])
    return ast.dump(tree).encode()


def _is_string_statement(node: ast.stmt) -> bool:
    return (
        isinstance(node, ast.Expr)
        and isinstance(node.value, ast.Constant)
        and isinstance(node.value.value, str)
    )
