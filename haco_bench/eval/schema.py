"""The result JSON that `haco-bench evaluate` writes (schema ``haco-bench/eval-result``).

Version 1. Top level::

    schema          "haco-bench/eval-result"
    schema_version  1
    policy          {spec, name, checksum}       checksum: sha256 of the checkpoint files,
                                                 or of the built-in/factory policy's source
    settings        {episodes, seed, images, image_size, max_steps, device, video, plots,
                     workers, backend, inference?, sensor_dropout?, sensor_noise?}
                                                 seed: null = each task spec's eval seeds;
                                                 inference: a checkpoint's overridden
                                                 inference settings, only when given;
                                                 sensor_dropout (P > 0), sensor_noise
                                                 (a level name): a robustness run, only
                                                 when given (docs/sensor-noise.md)
    tasks           {env id: task}
    mean_rate       mean over tasks of the success rate
    provenance      {tool, git {sha, dirty}, versions {python, haco-bench, mujoco,
                     gymnasium, numpy, pyarrow, torch}, platform, cpu, cpu_count,
                     kernels {pinned, native_reason, env, late, cpu_flags} (see
                     haco_bench.kernels; absent in results made before it), date (UTC),
                     command, policy_checksum, seeds {rule, start {env id: seed}, episodes},
                     wall_s, policy_server?} policy_server: for a ws:// policy, the
                     server's metadata (name, checksum, ...) and its url

A task::

    spec_sha256        sha256 of the task's TOML spec the episodes ran on
    code_sha256        sha256 of the task's code and physics, as syntax trees without
                       docstrings (`haco_bench.provenance.sources_sha256`; task module, its plan,
                       tasks/base.py, sim/, control/, sensing/, envs/;
                       `haco_bench.eval.runner.code_files`); absent
                       in results made before it, which the leaderboard marks stale
    max_episode_steps  the episode cap used
    seeds              [first, last] (episode i uses first + i)
    summary            {successes, episodes, rate, ci95 [lo, hi] (Wilson 95 %),
                        failures {reason: count}, mean_force_n (over contact-active pad
                        readings > 0.05 N), peak_force_n, excess_force_ns (mean per
                        episode of the integral of force above the task's safe_force_n),
                        mean_steps, mean_wall_s}
    episodes           [row]

A row (one episode)::

    task, index, seed, success, failure (null | a task failure | "timeout" |
    "policy_error"), failure_step (the step the episode ended on when it failed), error
    (policy_error's one-line reason, else null), progress (final), steps, mean_force_n,
    peak_force_n, excess_force_ns, active_force_sum_n, active_readings,
    clipped_action_entries, artifacts {video?, plot?} (paths relative to the JSON file),
    wall_s

Everything but ``wall_s``, ``settings.workers``/``backend`` and ``provenance`` is a
function of (policy, tasks, settings): the same whatever the parallelism.

`load_result` checks what it reads: every row well-formed (`row_problem`) and the episode
its place says (task, index, seed), every summary and ``mean_rate`` exactly what the rows
give (`haco_bench.eval.metrics.summarize`), so a result edited by hand cannot render.
A resumed run records ``provenance.resumed`` {rows_kept, from}: the rows it kept from an
interrupted run's ``<out>.partial.jsonl``.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from haco_bench.errors import HacoError, one_line
from haco_bench.eval.metrics import summarize

SCHEMA = "haco-bench/eval-result"
SCHEMA_VERSION = 1
SUMMARY_KEYS = (
    "successes", "episodes", "rate", "ci95", "failures", "mean_force_n", "peak_force_n",
    "excess_force_ns", "mean_steps", "mean_wall_s",
)  # fmt: skip
_NUMBER = (int, float)
ROW_TYPES: dict[str, tuple[type, ...]] = {
    "task": (str,), "index": (int,), "seed": (int,), "success": (bool,),
    "failure": (str, type(None)), "failure_step": (int, type(None)), "error": (str, type(None)),
    "progress": _NUMBER, "steps": (int,), "mean_force_n": _NUMBER, "peak_force_n": _NUMBER,
    "excess_force_ns": _NUMBER, "active_force_sum_n": _NUMBER, "active_readings": (int,),
    "clipped_action_entries": (int,), "artifacts": (dict,), "wall_s": _NUMBER,
}  # fmt: skip


def row_problem(row: object) -> str | None:
    """What is wrong with an episode row (see the module docstring): a missing key, a value
    of the wrong type, a negative or non-finite number, a success with a failure (or a
    failure without one); None for a well-formed row."""
    if not isinstance(row, dict):
        return f"is a {type(row).__name__}, not an episode row"
    missing = [k for k in ROW_TYPES if k not in row]
    if missing:
        return f"lacks {missing}"
    for key, types in ROW_TYPES.items():
        value = row[key]
        if (isinstance(value, bool) and bool not in types) or not isinstance(value, types):
            return f"has {key} = {value!r}, expected {' or '.join(t.__name__ for t in types)}"
        number = isinstance(value, int | float) and not isinstance(value, bool)
        if number and not (math.isfinite(value) and value >= 0):
            return f"has {key} = {value!r}, expected a finite number >= 0"
    if not all(isinstance(v, str) for v in row["artifacts"].values()):
        return f"has artifacts = {row['artifacts']!r}, expected paths"
    if row["success"] == (row["failure"] is not None):
        return f"has success {row['success']} with failure {row['failure']!r}"
    return None


class ResultError(HacoError, ValueError):
    """A result file that is not a readable version-1 evaluation result."""


def load_result(path: str | Path) -> dict[str, Any]:
    """Read and check a result JSON; ResultError with a one-line reason otherwise."""
    path = Path(path)
    try:
        result = json.loads(path.read_text())
    except (OSError, ValueError) as err:
        raise ResultError(f"{path}: not a readable JSON file ({one_line(err)})") from None
    if not isinstance(result, dict) or result.get("schema") != SCHEMA:
        raise ResultError(f"{path}: not a {SCHEMA} file")
    if result.get("schema_version") != SCHEMA_VERSION:
        raise ResultError(
            f"{path}: schema_version {result.get('schema_version')!r}, this haco-bench reads "
            f"{SCHEMA_VERSION}"
        )
    for key in ("policy", "settings", "tasks", "provenance"):
        if not isinstance(result.get(key), dict):
            raise ResultError(f"{path}: missing {key!r}")
    for key in ("spec", "name", "checksum"):
        if not isinstance(result["policy"].get(key), str):
            raise ResultError(
                f"{path}: policy.{key} is {result['policy'].get(key)!r}, not a string"
            )
    prov = result["provenance"]
    for key in ("git", "versions", "kernels"):
        if prov.get(key) is not None and not isinstance(prov[key], dict):
            raise ResultError(f"{path}: provenance.{key} is {prov[key]!r}, not a mapping")
    command = prov.get("command")
    if command is not None and not (
        isinstance(command, list) and all(isinstance(c, str) for c in command)
    ):
        raise ResultError(f"{path}: provenance.command is {command!r}, not a list of strings")
    for env_id, task in result["tasks"].items():
        summary = task.get("summary") if isinstance(task, dict) else None
        missing = [k for k in SUMMARY_KEYS if not isinstance(summary, dict) or k not in summary]
        if missing:
            raise ResultError(f"{path}: task {env_id} summary lacks {missing}")
        rows = task.get("episodes")
        if not isinstance(rows, list) or len(rows) != result["settings"].get("episodes"):
            raise ResultError(f"{path}: task {env_id} has no episode row for every episode")
        _check_rows(path, env_id, task)
        for key, value in summarize(rows).items():  # the summary is what its rows give
            if summary[key] != value or type(summary[key]) is not type(value):
                raise ResultError(
                    f"{path}: task {env_id} summary.{key} is {summary[key]!r}, its episode rows "
                    f"give {value!r}"
                )
    rates = [task["summary"]["rate"] for task in result["tasks"].values()]
    mean = round(sum(rates) / len(rates), 4) if rates else None
    if result.get("mean_rate") != mean:
        raise ResultError(
            f"{path}: mean_rate is {result.get('mean_rate')!r}, its tasks' rates give {mean!r}"
        )
    return result


def _check_rows(path: Path, env_id: str, task: dict[str, Any]) -> None:
    """Each row well-formed and the episode its place says: task ``env_id``, index i, seed
    first + i (``task["seeds"]``)."""
    seeds = task.get("seeds")
    if not (isinstance(seeds, list) and len(seeds) == 2 and all(type(s) is int for s in seeds)):
        raise ResultError(f"{path}: task {env_id} seeds is {seeds!r}, expected [first, last]")
    rows = task["episodes"]
    if seeds[1] - seeds[0] + 1 != len(rows):
        raise ResultError(f"{path}: task {env_id} seeds {seeds} do not match its {len(rows)} rows")
    for i, row in enumerate(rows):
        problem, place = row_problem(row), (env_id, i, seeds[0] + i)
        if problem is None and (row["task"], row["index"], row["seed"]) != place:
            problem = f"is {row['task']} index {row['index']} seed {row['seed']}"
        if problem is not None:
            raise ResultError(f"{path}: task {env_id} episode {i} (seed {seeds[0] + i}) {problem}")
