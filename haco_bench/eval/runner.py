"""`haco-bench evaluate`: seeded, parallel, resumable evaluation of one policy (DESIGN §9).

Seeds. Episode ``i`` of a task runs on seed ``eval_seed_start + i`` of that task's spec
(``--seed S`` replaces the start), a range disjoint from the collection seeds. Each
episode runs in a fresh env (:func:`haco_bench.eval.episode.run_episode`), so its result
depends only on (policy, task, seed): the rows are the same whatever the number of
workers or the backend, except their ``wall_s``.

Before any episode starts the run is checked: the tasks exist, the numbers make sense,
the device is there, and the policy loads (a missing or corrupt checkpoint, a factory that
cannot be imported or raises) — each stops the run with a one-line :class:`EvalError`.
Faults of a running policy end only that episode, as ``policy_error``.

Resume. Finished rows are appended to ``<out>.partial.jsonl`` (a header with the
settings, then one JSON row per line, fsynced); rerunning the same command after an
interruption keeps them and runs only the rest. The result JSON is written atomically
at the end and the partial file removed.

Backends: ``process`` (spawned worker processes, :mod:`haco_bench.parallel`; one worker
runs in-process) and ``ray`` (the same episode function as Ray tasks; ``ray.init()``
honours ``RAY_ADDRESS`` for a cluster; needs the optional ``ray`` extra).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import sys
import time
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any, Literal
from urllib.parse import urlsplit

import haco_bench
from haco_bench import kernels
from haco_bench import provenance as _provenance
from haco_bench.data.layout import atomic_write_bytes
from haco_bench.errors import HacoError, one_line, require_int
from haco_bench.eval.episode import EpisodeJob, run_episode
from haco_bench.eval.lock import exclusive
from haco_bench.eval.metrics import summarize
from haco_bench.eval.schema import SCHEMA, SCHEMA_VERSION, row_problem
from haco_bench.expert.plans import PLANS
from haco_bench.policies import BUILTIN_POLICIES, load_policy, policy_checksum, policy_kwargs
from haco_bench.registration import env_id, make_env, registered_tasks, resolve_task
from haco_bench.sensing.noise import ALIASES as NOISE_ALIASES
from haco_bench.sensing.noise import NAMES as NOISE_NAMES
from haco_bench.sensing.noise import OFF
from haco_bench.serving.client import RemotePolicy, is_remote, remote_info
from haco_bench.spaces import CAMERAS
from haco_bench.tasks import task_class
from haco_bench.tasks.base import TASKS
from haco_bench.tasks.spec import VALIDATION_SEED_START

BACKENDS = ("process", "ray")
PARTIAL_FORMAT = 1


class EvalError(HacoError, ValueError):
    """An evaluation that cannot start (bad arguments, tasks, device or policy)."""


# ----------------------------------------------------------------------------- checks
def resolve_tasks(tasks: str | Sequence[str]) -> list[str]:
    """Task names for ``all``, one id, a comma-separated list, or a sequence of ids."""
    if isinstance(tasks, str):
        tasks = [t.strip() for t in tasks.split(",") if t.strip()]
    if list(tasks) == ["all"]:
        return [info["task"] for info in registered_tasks().values()]
    if not tasks:
        raise EvalError("no task given")
    names = [resolve_task(t) for t in tasks]
    return list(dict.fromkeys(names))


def _check_device(device: str) -> None:
    if device not in ("cpu", "cuda") and not device.startswith("cuda:"):
        raise EvalError(f"--device must be cpu or cuda, got {device!r}")
    if device != "cpu":
        import torch

        if not torch.cuda.is_available():
            raise EvalError(f"--device {device}: torch {torch.__version__} sees no CUDA device")


def _check_inference(inference) -> tuple[tuple[str, float], ...]:
    """The overrides as sorted (name, number) pairs; EvalError unless names map to finite numbers."""
    if inference is None:
        return ()
    if not isinstance(inference, Mapping):
        raise EvalError(f"--inference must map setting names to numbers, got {inference!r}")
    for key, value in inference.items():
        number = isinstance(value, int | float) and not isinstance(value, bool)
        if not isinstance(key, str) or not number or not math.isfinite(value):
            raise EvalError(
                f"--inference {key}={value!r}: expected a setting name and a finite number"
            )
    return tuple(sorted(inference.items()))


def _probe_policy(
    policy: str, task: str, device: str, inference=(), images: bool = False, size: int = 32
) -> None:
    """Load the policy once on the first task's env: a policy that cannot load stops the
    run here, with its reason, instead of failing every episode. A policy server checks
    the env's spaces: it gets the cameras and image size of the run."""
    remote = is_remote(policy)
    env = make_env(task, CAMERAS if remote and images else (), size if remote else 32)
    try:
        env.reset(seed=0)
        try:
            probe = load_policy(policy, env=env, **policy_kwargs(policy, 0, device, inference))
            if isinstance(probe, RemotePolicy):
                probe.close()
        except HacoError as err:
            raise EvalError(f"policy {policy!r} cannot be loaded: {err}") from None
        except Exception as err:  # noqa: BLE001  (a factory's own exception)
            line = one_line(err, with_type=True)
            raise EvalError(f"policy {policy!r} cannot be loaded: {line}") from None
    finally:
        env.close()


def spec_sha256(task: str) -> str:
    from haco_bench.paths import tasks_dir

    return "sha256:" + hashlib.sha256((tasks_dir() / f"{task}.toml").read_bytes()).hexdigest()


def code_files(task: str) -> list[Path]:
    """The source files that make task ``task``'s physics and its scripted plan: the task
    module (objects, randomisation, judging), its plan module, ``tasks/base.py`` and every
    module of ``haco_bench.sim`` (scene, robot, poses), ``haco_bench.control`` (IK, servos,
    action handling), ``haco_bench.sensing`` (what the expert and policies sense) and the
    env itself (``haco_bench.envs``)."""
    pkg = Path(haco_bench.__file__).parent
    module = TASKS[task].split(":")[0]
    files = [pkg / (m.removeprefix("haco_bench.").replace(".", "/") + ".py")
             for m in (module, PLANS[task], "haco_bench.tasks.base")]  # fmt: skip
    return files + [
        f for d in ("sim", "control", "sensing", "envs") for f in sorted((pkg / d).rglob("*.py"))
    ]


def code_sha256(task: str) -> str:
    """`provenance.sources_sha256` over `code_files` (package-relative names): a result
    made on other task code is marked stale (``‡``) on the leaderboard, like one on another
    spec; an edited comment, docstring or layout leaves it current."""
    pkg = Path(haco_bench.__file__).parent
    return _provenance.sources_sha256((f.relative_to(pkg).as_posix(), f) for f in code_files(task))


def policy_name(policy: str, remote: Mapping[str, Any] | None = None) -> str:
    """A checkpoint's directory name, a policy server's name for what it serves
    (``remote``: its `remote_info`; without it, HOST:PORT), else the spec."""
    if is_remote(policy):
        return str(remote["name"]) if remote else urlsplit(policy).netloc
    p = Path(policy)
    return p.name if p.is_dir() else policy


# ----------------------------------------------------------------------------- backends
def _process_backend(jobs: list[EpisodeJob], workers: int) -> Iterator[dict[str, Any]]:
    if workers == 1:
        for job in jobs:
            yield run_episode(job)
        return
    from haco_bench.parallel import in_order

    yield from in_order(run_episode, [(job,) for job in jobs], workers)


def _ray_backend(jobs: list[EpisodeJob], workers: int) -> Iterator[dict[str, Any]]:
    import ray  # evaluate() checked that it imports

    from haco_bench.parallel import ordered

    if not ray.is_initialized():
        address = os.environ.get("RAY_ADDRESS")
        ray.init(address=address, num_cpus=None if address else workers,
                 include_dashboard=False, log_to_driver=False)  # fmt: skip
    # the pinned CPU kernels travel with the task: a cluster's workers do not inherit this
    # process's environment, and a worker that loaded numpy first would ignore them
    pins = {k: v for k, v in kernels.state()["env"].items() if v is not None}
    options: dict[str, Any] = {"num_cpus": 1}
    if pins:
        options["runtime_env"] = {"env_vars": pins}
    task = ray.remote(**options)(run_episode)
    yield from ordered(task.remote, ray.get, jobs, 2 * workers)


# ----------------------------------------------------------------------------- resume
def _partial_path(out: Path) -> Path:
    return out.with_name(out.name + ".partial.jsonl")


def _load_partial(
    path: Path, header: dict[str, Any], seeds: Mapping[tuple[str, int], int]
) -> dict[tuple[str, int], dict]:
    """The rows an interrupted run left in ``path``, by (env id, index); EvalError if it ran
    other settings or holds a row that is not an episode of this run (``seeds``: the seed
    of each (env id, index))."""
    if not path.is_file():
        return {}
    try:
        lines = path.read_text().splitlines()
    except (OSError, UnicodeDecodeError) as err:
        raise EvalError(f"cannot read {path}: {one_line(err)}") from None
    try:
        head = json.loads(lines[0]) if lines else None
    except ValueError:
        head = None
    if head != header:
        raise EvalError(
            f"{path} holds an interrupted evaluation with other settings; rerun that "
            "command to finish it, or delete the file"
        )
    rows = {}
    for n, line in enumerate(lines[1:], 2):
        try:
            row = json.loads(line)
        except ValueError:  # a line cut by a crash mid-write: that episode reruns
            continue
        problem = row_problem(row)
        if problem is None:
            key = (row["task"], row["index"])
            if seeds.get(key) != row["seed"]:
                problem = (
                    f"is {row['task']} index {row['index']} seed {row['seed']}, not an episode "
                    "of this run"
                )
        if problem is not None:
            raise EvalError(
                f"{path} line {n}: the row {problem}; delete that line (its episode reruns) "
                "or the file"
            )
        rows[key] = row
    return rows


class _PartialLog:
    def __init__(self, path: Path, header: dict[str, Any], rows: list[dict]) -> None:
        text = "".join(json.dumps(obj) + "\n" for obj in (header, *rows))
        try:
            atomic_write_bytes(path, text.encode())  # rewrite: drops a crashed run's cut line
            self.path, self.f = path, open(path, "a")
        except OSError as err:
            raise EvalError(f"cannot write {path}: {one_line(err)}") from None

    def add(self, row: dict) -> None:
        try:
            self.f.write(json.dumps(row) + "\n")
            self.f.flush()
            os.fsync(self.f.fileno())
        except OSError as err:
            raise EvalError(
                f"cannot write {self.path}: {one_line(err)}; rerun the same command to resume"
            ) from None

    def close(self) -> None:
        self.f.close()


# -------------------------------------------------------------------------- arguments
@dataclasses.dataclass(frozen=True, kw_only=True)
class EvalArgs:
    """Evaluate a policy on N episodes per task (seed eval_seed_start + i of each task spec,
    or --seed + i), in parallel worker processes; results are the same whatever --workers.
    Writes the result JSON (schema haco-bench/eval-result v1) and artifacts next to it; rerun
    the same command to resume an interrupted run."""

    policy: str
    """checkpoint directory, expert, expert-nominal, random, module:factory, or
    ws://HOST:PORT[?timeout=S] (a policy server, haco-bench serve)"""
    task: str = "all"
    """task id, comma-separated ids, or all"""
    episodes: int = 20
    """episodes per task"""
    seed: int | None = None
    """first seed (default: each task's eval_seed_start)"""
    workers: int = min(os.cpu_count() or 1, 8)
    """worker processes (default: CPU count, at most 8)"""
    out: str | None = None
    """result JSON (default eval_out/<policy>__<task>.json)"""
    video: int = dataclasses.field(default=0, metadata={"metavar": "K"})
    """write mp4s of the first K episodes of each task"""
    plots: bool = False
    """write a force/torque PNG per episode"""
    device: str = "cpu"
    """cpu or cuda, for learned policies"""
    backend: Literal["process", "ray"] = "process"
    """worker processes or Ray tasks (optional ray extra)"""
    images: bool | None = None
    """cameras on or off (default: on for checkpoints and factories, off for expert,
    expert-nominal and random)"""
    image_size: int = 128
    """camera image side (px)"""
    max_steps: int | None = None
    """cap on steps per episode"""
    name: str | None = None
    """policy name in tables (default: the spec)"""
    inference: tuple[str, ...] = dataclasses.field(
        default=(), metadata={"action": "append", "metavar": "NAME=NUMBER"}
    )
    """override a checkpoint's inference setting (repeatable), e.g. noise_scale=0.5 or
    execute_steps=5; kept in the result's settings"""
    sensor_dropout: float = dataclasses.field(default=0.0, metadata={"metavar": "P"})
    """drop each fingertip pad and each hand joint-torque channel with probability P per
    episode (zeros, mask 0); kept in the result's settings (a robustness row)"""
    sensor_noise: str = dataclasses.field(default="off", metadata={"metavar": "LEVEL"})
    """fingertip wrench noise: off, on (= typical) or high (docs/sensor-noise.md); kept in
    the result's settings (a robustness row)"""
    progress: bool = True
    """show a progress bar"""

    def evaluate_kwargs(self) -> dict[str, Any]:
        """The arguments of `evaluate` these settings give (everything but ``command``)."""
        kw = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        kw["tasks"] = kw.pop("task")
        suffix = sensor_suffix(self.sensor_dropout, self.sensor_noise)
        kw["out"] = self.out or default_out(self.policy, self.task, suffix)
        kw["inference"] = inference_overrides(self.inference)
        return kw


def default_out(policy: str, task: str, suffix: str = "") -> str:
    """``eval_out/<policy>__<task><suffix>.json`` with unsafe characters replaced."""
    safe = lambda x: "".join(c if c.isalnum() or c in "-_." else "_" for c in x)  # noqa: E731
    name = f"{safe(policy_name(policy))}__{safe(task.replace('HACo/', ''))}{safe(suffix)}"
    return f"eval_out/{name}.json"


def sensor_suffix(dropout: float, noise: str) -> str:
    """``__dropout0.1``, ``__noise-on``, both, or "" for clean sensors: what a robustness
    run adds to its default output name (so it never takes a clean run's file)."""
    parts = [f"dropout{dropout:g}"] if dropout else []
    parts += [f"noise-{noise}"] if noise != OFF else []
    return "".join(f"__{p}" for p in parts)


def check_sensors(dropout: float, noise: str) -> dict[str, Any]:
    """The settings entries of a robustness run ({} for clean sensors, so clean runs keep
    their old settings); EvalError unless 0 <= dropout <= 1 and noise is a known level."""
    number = isinstance(dropout, int | float) and not isinstance(dropout, bool)
    if not (number and math.isfinite(dropout) and 0.0 <= dropout <= 1.0):
        raise EvalError(f"--sensor-dropout must be a number in [0, 1], got {dropout!r}")
    if not isinstance(noise, str) or noise not in NOISE_NAMES:
        raise EvalError(f"--sensor-noise must be one of {list(NOISE_NAMES)}, got {noise!r}")
    out: dict[str, Any] = {}
    if dropout:
        out["sensor_dropout"] = float(dropout)
    if noise != OFF:  # the level's own name: "on" and "typical" are one setting
        out["sensor_noise"] = NOISE_ALIASES.get(noise, noise)
    return out


def inference_overrides(items: Sequence[str] | None) -> dict[str, float] | None:
    """``["noise_scale=0.5", "execute_steps=5"]`` -> {name: int or float}; EvalError if malformed."""
    if not items:
        return None
    out: dict[str, float] = {}
    for item in items:
        key, sep, text = item.partition("=")
        try:
            if not (sep and key):
                raise ValueError
            out[key] = int(text) if text.lstrip("+-").isdigit() else float(text)
        except ValueError:
            raise EvalError(f"--inference wants NAME=NUMBER, got {item!r}") from None
    return out


# ----------------------------------------------------------------------------- evaluate
def evaluate(
    policy: str,
    tasks: str | Sequence[str] = "all",
    *,
    episodes: int = 20,
    seed: int | None = None,
    workers: int = 1,
    out: str | Path = "eval_out/result.json",
    video: int = 0,
    plots: bool = False,
    device: str = "cpu",
    backend: str = "process",
    images: bool | None = None,
    image_size: int = 128,
    max_steps: int | None = None,
    name: str | None = None,
    progress: bool = True,
    command: Sequence[str] | None = None,
    inference: Mapping[str, float] | None = None,
    seed_note: bool = True,
    sensor_dropout: float = 0.0,
    sensor_noise: str = "off",
) -> dict[str, Any]:
    """Evaluate ``policy`` on ``tasks``; writes and returns the result (schema in
    :mod:`haco_bench.eval.schema`). Artifacts go to ``<out without .json>/``.
    ``seed_note``: say on stderr, with ``progress``, that eval seeds are for final rows.

    ``images=None`` gives cameras to every policy except the built-in ones, which never
    look at them; ``max_steps`` caps episodes (default: each task's ``max_episode_steps``).
    ``inference`` overrides a checkpoint's weight-free inference settings (e.g.
    ``{"noise_scale": 0.5}``); they are part of ``settings``, so a resume must repeat them.
    ``sensor_dropout`` and ``sensor_noise`` (the env's, per episode) make a robustness run:
    recorded in ``settings`` when not clean, which keeps the row off the main leaderboard.
    """
    from tqdm import tqdm

    t0 = time.perf_counter()
    names = resolve_tasks(tasks)
    require_int("--episodes", episodes, EvalError)
    require_int("--workers", workers, EvalError)
    require_int("--video", video, EvalError, minimum=0)
    require_int("--seed", seed, EvalError, minimum=0, allow_none=True)
    require_int("--image-size", image_size, EvalError)
    require_int("--max-steps", max_steps, EvalError, allow_none=True)
    if backend not in BACKENDS:
        raise EvalError(f"--backend must be one of {list(BACKENDS)}, got {backend!r}")
    _check_device(device)
    overrides = _check_inference(inference)
    sensors = check_sensors(sensor_dropout, sensor_noise)
    specs = {t: task_class(t)().spec for t in names}
    for spec in specs.values():
        if seed is None and episodes > spec.eval_seed_count:
            raise EvalError(
                f"{spec.id} has {spec.eval_seed_count} eval seeds; --episodes {episodes} "
                "needs --seed to choose another range"
            )
    if backend == "ray":
        try:
            import ray  # noqa: F401
        except ImportError:
            raise EvalError("--backend ray needs Ray: pip install 'haco-bench[ray]'") from None
    images = policy not in BUILTIN_POLICIES if images is None else bool(images)
    out = Path(out)
    if out.is_dir():
        raise EvalError(f"--out {out} is a directory; give the result JSON's path")
    with exclusive(out, "haco-bench evaluate", EvalError):  # before anything is read or written
        _probe_policy(policy, names[0], device, overrides, images, image_size)
        art = (
            out.with_suffix("") if out.suffix == ".json" else out.with_name(out.name + "_artifacts")
        )
        for kind in [k for k, wanted in (("videos", video), ("plots", plots)) if wanted]:
            try:  # here, not in a worker halfway through the run
                (art / kind).mkdir(parents=True, exist_ok=True)
            except OSError as err:
                raise EvalError(f"cannot write the {kind} in {art}: {one_line(err)}") from None
        seeds = {t: (spec.eval_seed_start if seed is None else seed) for t, spec in specs.items()}
        on_eval = [spec.id for t, spec in specs.items()
                   if set(range(seeds[t], seeds[t] + episodes)) & set(spec.eval_seeds)]  # fmt: skip
        if on_eval and progress and seed_note:
            print(
                f"note: these are the eval seeds of {', '.join(on_eval)}: they are for final rows "
                f"only; make every choice (a limit, a plan, a checkpoint, a temperature) on "
                f"validation seeds (--seed {VALIDATION_SEED_START})",
                file=sys.stderr,
            )

        def artifact(kind: str, t: str, i: int, ext: str) -> str:
            name = f"{env_id(t).removeprefix('HACo/')}_{i:03d}_seed{seeds[t] + i}.{ext}"
            return str(art / kind / name)

        jobs = [
            EpisodeJob(
                policy=policy,
                task=t,
                seed=seeds[t] + i,
                index=i,
                images=images,
                image_size=image_size,
                max_steps=max_steps,
                device=device,
                video=artifact("videos", t, i, "mp4") if i < video else None,
                plot=artifact("plots", t, i, "png") if plots else None,
                inference=overrides,
                sensor_dropout=float(sensor_dropout),
                sensor_noise=sensor_noise,
            )  # fmt: skip
            for t in names
            for i in range(episodes)
        ]
        remote = remote_info(policy) if is_remote(policy) else None  # what the server serves
        checksum = remote["checksum"] if remote else policy_checksum(policy)
        shown = policy_name(policy, remote)
        settings = {
            "episodes": episodes, "seed": seed, "images": images, "image_size": image_size,
            "max_steps": max_steps, "device": device, "video": video, "plots": plots,
        }  # fmt: skip
        if overrides:  # absent otherwise, so runs without overrides keep their old settings
            settings["inference"] = dict(overrides)
        settings |= sensors  # absent for clean sensors, like inference
        header = {
            "format": PARTIAL_FORMAT,
            "policy": policy,
            "checksum": checksum,
            "tasks": [env_id(t) for t in names],
            "settings": settings,
            "kernels": kernels.state()["env"],  # rows of one file come from one set of kernels
        }
        partial = _partial_path(out)
        resumed = partial.is_file()
        done = _load_partial(partial, header, {(env_id(j.task), j.index): j.seed for j in jobs})
        todo = [j for j in jobs if (env_id(j.task), j.index) not in done]
        if resumed:
            print(
                f"resuming the interrupted evaluation in {partial}: {len(done)} of {len(jobs)} "
                "episodes kept, the rest run now",
                file=sys.stderr,
            )
        log = _PartialLog(partial, header, list(done.values()))
        rows = dict(done)
        try:
            source = (_ray_backend if backend == "ray" else _process_backend)(todo, workers)
            with tqdm(
                total=len(jobs), initial=len(done), desc=f"evaluate {shown}",
                unit="ep", disable=not progress, dynamic_ncols=True,
            ) as bar:  # fmt: skip
                ok = sum(r["success"] for r in done.values())
                bar.set_postfix_str(f"ok={ok}/{len(done)}")
                for row in source:
                    rows[(row["task"], row["index"])] = row
                    log.add(row)
                    ok += row["success"]
                    bar.set_postfix_str(f"ok={ok}/{len(rows)}", refresh=False)
                    bar.update(1)
        finally:
            log.close()
        result = {
            "schema": SCHEMA,
            "schema_version": SCHEMA_VERSION,
            "policy": {"spec": policy, "name": name or shown, "checksum": checksum},
            "settings": settings | {"workers": workers, "backend": backend},
            "tasks": {},
            "provenance": {},
        }
        for t in names:
            eid = env_id(t)
            task_rows = [rows[(eid, i)] for i in range(episodes)]
            for r in task_rows:
                r["artifacts"] = {k: _relative(v, out.parent) for k, v in r["artifacts"].items()}
            result["tasks"][eid] = {
                "spec_sha256": spec_sha256(t),
                "code_sha256": code_sha256(t),
                "max_episode_steps": max_steps or specs[t].max_episode_steps,
                "seeds": [seeds[t], seeds[t] + episodes - 1],
                "summary": summarize(task_rows),
                "episodes": task_rows,
            }
        rates = [v["summary"]["rate"] for v in result["tasks"].values()]
        result["mean_rate"] = round(sum(rates) / len(rates), 4)
        result["provenance"] = {
            **_provenance.base(
                "haco-bench evaluate", list(sys.argv if command is None else command)
            ),
            "policy_checksum": checksum,
            **({"policy_server": remote} if remote else {}),
            "seeds": {
                "rule": "episode i of a task uses seed start + i",
                "start": {env_id(t): s for t, s in seeds.items()},
                "episodes": episodes,
            },
            **({"resumed": {"rows_kept": len(done), "from": str(partial)}} if resumed else {}),
            "wall_s": round(time.perf_counter() - t0, 2),
        }
        try:
            atomic_write_bytes(out, (json.dumps(result, indent=2) + "\n").encode())
        except OSError as err:
            raise EvalError(
                f"cannot write {out}: {one_line(err)}; the finished rows stay in {partial}: "
                "rerun the same command to write it"
            ) from None
        partial.unlink(missing_ok=True)
        return result


def _relative(path: str, root: Path) -> str:
    try:
        return Path(path).resolve().relative_to(root.resolve()).as_posix()
    except ValueError:
        return str(path)
