"""`haco-bench reproduce RECIPE`: collect, train, select and evaluate a recipe's cells.

A recipe (TOML, e.g. ``leaderboards/recipes/table1.toml``) names datasets (``[data.NAME]``:
task, episodes, images, seed start, DART noise), policies (``[policies.NAME]``: a
``haco-bench train`` policy type and one training setting used on every task), the
selection (``[select]``: validation seeds per candidate and the inference candidates,
e.g. noise temperatures) and the final evaluation (``[evaluate]``: eval seeds per task).
A cell is one policy on one dataset; ``cells`` lists them (default: every policy on every
dataset). Per cell, in ``WORKDIR/cells/POLICY__DATA/``:

1. collect: the dataset ``WORKDIR/data/DATA`` (shared by every cell that names it);
2. train: ``train/`` (resumed after a kill, as ``haco-bench train --resume``);
3. select: each candidate on the validation seeds (``select/K.json``): every inference
   entry on the last checkpoint, or with ``[select] steps`` on the checkpoint of each of
   those training steps (kept by the training as ``train/steps/STEP``); the best success
   count wins, the first on a tie;
4. evaluate: the chosen candidate once on the task's eval seeds (``eval.json``), copied to
   ``WORKDIR/results/`` and rendered into ``WORKDIR/leaderboard.md``. Every result is
   named ``RECIPE:POLICY`` (e.g. ``table1:haco``), so a recipe's cells keep their own
   leaderboard row beside results of the same policy type made by other commands.

``cell.json`` records the cell's inputs (its recipe sections, the dataset's metadata hash,
the code's hash) and each stage's wall time, written atomically after every stage. A
done cell whose inputs are unchanged is skipped. When they changed, what the first changed
stage and the ones after it made goes to ``cells/POLICY__DATA.old-N`` (nothing is deleted)
and is redone: another ``[select]`` or ``[evaluate]`` keeps the training, anything else
(data, policy, code, the ``[select] steps`` the training keeps) redoes the cell. Every stage resumes after a
kill, so rerunning the command finishes what was left. ``stop_after`` (``collect``,
``train`` or ``select``) ends every cell after that stage, undone: a setting can be
compared on the validation seeds without spending the eval seeds, and the same command
without it finishes the cells.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import shutil
import sys
import time
import tomllib
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import haco_bench
from haco_bench.collect.runner import collect
from haco_bench.data.layout import atomic_write_json, content_hash
from haco_bench.errors import HacoError, one_line
from haco_bench.eval import leaderboard
from haco_bench.eval.runner import evaluate
from haco_bench.policies import KEPT_DIR, TRAIN_ARGS, TRAIN_RUN, checkpoint_config, entry_point
from haco_bench.provenance import sources_sha256
from haco_bench.registration import env_id, resolve_task
from haco_bench.tasks.spec import VALIDATION_SEED_START

DATA_KEYS = {"task", "episodes", "images", "image_size", "seed_start", "noise", "max_steps",
             "keep_failures"}  # fmt: skip
TRAIN_KEYS = {"policy", "steps", "batch_size", "lr", "weight_decay", "warmup", "grad_clip",
              "seed", "ema", "checkpoint_every", "config", "decision_weight"}  # fmt: skip
STAGES = ("collect", "train", "select", "evaluate")


class RecipeError(HacoError, ValueError):
    """A recipe that cannot be run as written (one line)."""


@dataclasses.dataclass(frozen=True)
class Cell:
    policy: str  # the recipe's policy section name
    data: str  # the recipe's data section name

    @property
    def name(self) -> str:
        return f"{self.policy}/{self.data}"

    @property
    def dirname(self) -> str:
        return f"{self.policy}__{self.data}"


@dataclasses.dataclass(frozen=True)
class Recipe:
    name: str
    data: dict[str, dict[str, Any]]
    policies: dict[str, dict[str, Any]]
    select: dict[str, Any]
    evaluate: dict[str, Any]
    cells: tuple[Cell, ...]


def load_recipe(path: str | Path) -> Recipe:
    """Read and check a recipe; RecipeError naming what is wrong."""
    path = Path(path)
    try:
        raw = tomllib.loads(path.read_text())
    except OSError as err:
        raise RecipeError(f"cannot read recipe {path}: {one_line(err)}") from None
    except tomllib.TOMLDecodeError as err:
        raise RecipeError(f"recipe {path} is not valid TOML: {one_line(err)}") from None
    unknown = set(raw) - {"name", "data", "policies", "select", "evaluate", "cells"}
    if unknown:
        raise RecipeError(f"recipe {path}: unknown keys {sorted(unknown)}")
    data, policies = raw.get("data", {}), raw.get("policies", {})
    if not data or not policies:
        raise RecipeError(f"recipe {path} needs [data.NAME] and [policies.NAME] sections")
    for name, d in data.items():
        if set(d) - DATA_KEYS or "task" not in d or "episodes" not in d:
            raise RecipeError(
                f"recipe {path}: [data.{name}] needs task and episodes, may have {sorted(DATA_KEYS)}"
            )
        resolve_task(d["task"])  # an unknown task: one line
    for name, p in policies.items():
        if set(p) - TRAIN_KEYS or "policy" not in p or "steps" not in p:
            raise RecipeError(
                f"recipe {path}: [policies.{name}] needs policy and steps, may have {sorted(TRAIN_KEYS)}"
            )
    select = {"seeds": 10, "inference": [{}], "max_steps": None, "steps": None,
              **raw.get("select", {})}  # fmt: skip
    if set(select) - {"seeds", "inference", "max_steps", "steps"} or not select["inference"]:
        raise RecipeError(
            f"recipe {path}: [select] takes seeds, max_steps, steps and a non-empty inference list"
        )
    for name, p in policies.items():  # each setting, keeping [select] steps, checked now
        try:
            entry_point(TRAIN_ARGS)(
                dataset="", out="", keep_steps=tuple(select["steps"] or ()), **p
            )
        except (HacoError, TypeError) as err:
            raise RecipeError(f"recipe {path}: [policies.{name}]: {one_line(err)}") from None
    ev = {"episodes": 50, "max_steps": None, **raw.get("evaluate", {})}
    if set(ev) != {"episodes", "max_steps"}:
        raise RecipeError(f"recipe {path}: [evaluate] takes episodes and max_steps")
    pairs = raw.get("cells") or [[p, d] for p in policies for d in data]
    cells = []
    for pair in pairs:
        if len(pair) != 2 or pair[0] not in policies or pair[1] not in data:
            raise RecipeError(f"recipe {path}: cell {pair} is not [policy, data] of its sections")
        cells.append(Cell(*pair))
    return Recipe(raw.get("name", path.stem), data, policies, select, ev, tuple(cells))


def code_hash() -> str:
    """sha256 over the Python sources of haco_bench and haco_policy and the task specs,
    each as `provenance.source_digest`: editing a comment, a docstring or the layout leaves
    it as is."""
    roots = [Path(haco_bench.__file__).parent]
    policy = importlib.util.find_spec("haco_policy")
    if policy is not None and policy.origin:
        roots.append(Path(policy.origin).parent)
    return sources_sha256(
        (f.relative_to(r.parent).as_posix(), f)
        for r in roots
        for f in sorted(r.rglob("*.py")) + sorted(r.rglob("*.toml"))
    )


def first_changed(old: dict[str, Any], new: dict[str, Any]) -> str | None:
    """The first stage whose inputs differ between two cells' inputs: ``train`` (the data,
    the policy, the dataset, the code, or the training steps selection picks from),
    ``select``, ``evaluate``, or None."""
    steps = lambda i: i["select"].get("steps")  # noqa: E731  (kept by the training)
    keys = ("data", "policy", "dataset", "code")
    if any(old.get(k) != new.get(k) for k in keys) or steps(old) != steps(new):
        return "train"
    for stage in ("select", "evaluate"):
        if old.get(stage) != new.get(stage):
            return stage
    return None if old == new else "train"


class Runner:
    def __init__(
        self,
        recipe: Recipe,
        workdir: Path,
        workers: int,
        progress: bool,
        stop_after: str | None = None,
    ) -> None:
        self.recipe, self.workdir, self.workers, self.progress = recipe, workdir, workers, progress
        self.stop_after = stop_after
        self.code = code_hash()

    def result_name(self, cell: Cell) -> str:
        """The name a cell's results carry: ``RECIPE:POLICY``."""
        return f"{self.recipe.name}:{cell.policy}"

    # ----------------------------------------------------------------------- stages
    def dataset(self, name: str) -> Path:
        d = self.recipe.data[name]
        out = self.workdir / "data" / name
        collect(
            d["task"], d["episodes"], out, workers=self.workers, images=d.get("images", True),
            image_size=d.get("image_size", 128), max_steps=d.get("max_steps"),
            noise=d.get("noise"), seed_start=d.get("seed_start"), progress=self.progress,
            keep_failures=d.get("keep_failures", False),
        )  # fmt: skip
        return out

    def train(self, cell: Cell, data: Path, out: Path) -> dict[str, Any]:
        """Train (or resume) the cell's run; returns the run's last step, smoothed loss and
        the seconds its optimizer steps took over every run of it (``steps_wall_s``: a
        stage resumed after a kill times only its last run, the checkpoint all of them)."""
        p = self.recipe.policies[cell.policy]
        keep = tuple(self.recipe.select["steps"] or ())
        args = entry_point(TRAIN_ARGS)(dataset=str(data), out=str(out), progress=self.progress,
                                  resume=(out / "train_state.pt").exists(), keep_steps=keep,
                                  **p)  # fmt: skip
        entry_point(TRAIN_RUN)(args)
        extra = checkpoint_config(out).get("extra", {})
        wall = extra.get("wall_s")
        return {"step": extra.get("step"), "loss": extra.get("loss"),
                "steps_wall_s": round(wall, 3) if wall is not None else None}  # fmt: skip

    def run_eval(self, ckpt: Path, task: str, episodes: int, seed: int | None, out: Path,
                 inference: dict, name: str, max_steps: int | None) -> dict:  # fmt: skip
        eid = env_id(resolve_task(task))
        command = ["haco-bench", "evaluate", "--policy", str(ckpt), "--task", eid,
                   "--episodes", str(episodes), "--workers", str(self.workers), "--out", str(out),
                   "--name", name]  # fmt: skip
        command += ["--seed", str(seed)] if seed is not None else []
        command += ["--max-steps", str(max_steps)] if max_steps is not None else []
        command += [x for k, v in inference.items() for x in ("--inference", f"{k}={v}")]
        return evaluate(
            str(ckpt), eid, episodes=episodes, seed=seed, workers=self.workers, out=out,
            inference=inference or None, name=name, progress=self.progress, seed_note=False,
            command=command, max_steps=max_steps,
        )  # fmt: skip

    # ------------------------------------------------------------------------- a cell
    def candidates(self, cell: Cell) -> list[tuple[int, dict]]:
        """The (training step, inference settings) pairs that selection tries, in order:
        every ``[select] steps`` entry (default the last step) with every inference entry."""
        sel = self.recipe.select
        steps = sel["steps"] or [self.recipe.policies[cell.policy]["steps"]]
        return [(s, inf) for s in steps for inf in sel["inference"]]

    def checkpoint(self, run_dir: Path, cell: Cell, step: int) -> Path:
        """The inference checkpoint of ``step`` of the cell's training run."""
        last = step == self.recipe.policies[cell.policy]["steps"]
        return run_dir if last else entry_point(KEPT_DIR)(run_dir, step)

    def inputs(self, cell: Cell, data: Path) -> dict[str, Any]:
        r = self.recipe
        return {
            "data": r.data[cell.data], "policy": r.policies[cell.policy], "select": r.select,
            "evaluate": r.evaluate, "dataset": content_hash(data), "code": self.code,
        }  # fmt: skip

    def set_aside(self, cell: Cell, state: dict[str, Any], redo: str) -> dict[str, Any] | None:
        """Move what a cell made from stage ``redo`` on to ``cells/POLICY__DATA.old-N/``
        (nothing is deleted): the whole cell when its training changed, else its
        selection and evaluation files (and its result). Returns the state to go on from."""
        cdir = self.workdir / "cells" / cell.dirname
        k = 1
        while (aside := cdir.with_name(f"{cdir.name}.old-{k}")).exists():
            k += 1
        result = self.workdir / "results" / f"{cell.dirname}.json"
        if redo == "train":
            shutil.move(str(cdir), str(aside))
            kept, state = "the old cell", None
        else:
            aside.mkdir(parents=True)
            shutil.copy2(cdir / "cell.json", aside / "cell.json")
            for name in ("select", "eval.json") if redo == "select" else ("eval.json",):
                if (cdir / name).exists():
                    shutil.move(str(cdir / name), str(aside / name))
            stages = STAGES[: STAGES.index(redo)]
            state = state | {"stages": {s: v for s, v in state["stages"].items() if s in stages},
                             "done": False}  # fmt: skip
            kept = f"its training kept, the old {redo} files"
        if result.exists():
            shutil.move(str(result), str(aside / "result.json"))
        print(f"reproduce: {cell.name}: {redo} inputs changed, redone from {redo}; {kept} at {aside}", file=sys.stderr)  # fmt: skip
        return state

    def run_cell(self, cell: Cell) -> dict[str, Any]:
        cdir = self.workdir / "cells" / cell.dirname
        state_path = cdir / "cell.json"
        t0 = time.perf_counter()
        data = self.dataset(cell.data)
        collect_s = time.perf_counter() - t0
        inputs = self.inputs(cell, data)
        state = json.loads(state_path.read_text()) if state_path.exists() else None
        redo = None if state is None else first_changed(state["inputs"], inputs)
        if redo is not None:
            state = self.set_aside(cell, state, redo)
        if state is None:
            state = {"cell": cell.name, "inputs": inputs, "stages": {}, "done": False}
        else:
            state["inputs"] = inputs
        state["stages"].setdefault("collect", {"wall_s": round(collect_s, 1)})
        if state["done"]:
            return state
        cdir.mkdir(parents=True, exist_ok=True)
        atomic_write_json(state_path, state)
        if self.stop_after == "collect":
            return state
        task = self.recipe.data[cell.data]["task"]
        ckpt = cdir / "train"

        def stage(name: str, fn) -> Any:
            if name in state["stages"] and "result" in state["stages"][name]:
                return state["stages"][name]["result"]
            t = time.perf_counter()
            result = fn()
            state["stages"][name] = {"wall_s": round(time.perf_counter() - t, 1), "result": result}
            atomic_write_json(state_path, state)
            return result

        stage("train", lambda: self.train(cell, data, ckpt))
        if self.stop_after == "train":
            return state

        candidates = self.candidates(cell)

        def select() -> dict[str, Any]:
            scores, sel = [], self.recipe.select
            for k, (step, inf) in enumerate(candidates):
                res = self.run_eval(self.checkpoint(ckpt, cell, step), task, sel["seeds"],
                                    VALIDATION_SEED_START, cdir / "select" / f"{k}.json", inf,
                                    self.result_name(cell), sel["max_steps"])  # fmt: skip
                scores.append(res["tasks"][env_id(resolve_task(task))]["summary"]["successes"])
            best = max(range(len(scores)), key=lambda k: (scores[k], -k))
            return {"successes": scores, "chosen": best, "step": candidates[best][0]}

        chosen = stage("select", select)["chosen"]
        if self.stop_after == "select":
            return state
        step, inference = candidates[chosen]
        final_ckpt = self.checkpoint(ckpt, cell, step)

        def final() -> str:
            out = cdir / "eval.json"
            ev = self.recipe.evaluate
            self.run_eval(final_ckpt, task, ev["episodes"], None, out, inference,
                          self.result_name(cell), ev["max_steps"])  # fmt: skip
            results = self.workdir / "results"
            results.mkdir(exist_ok=True)
            shutil.copyfile(out, results / f"{cell.dirname}.json")
            return str(out)

        stage("evaluate", final)
        state["done"] = True
        atomic_write_json(state_path, state)
        return state

    # -------------------------------------------------------------------------- all
    def status(self, cells: Sequence[Cell], running: Cell | None) -> str:
        lines = [f"{'cell':32s} {'state':8s} " + " ".join(f"{s:>9s}" for s in STAGES)]
        for cell in cells:
            path = self.workdir / "cells" / cell.dirname / "cell.json"
            st = json.loads(path.read_text()) if path.exists() else {"stages": {}, "done": False}
            label = "done" if st["done"] else "running" if cell == running else "left"
            times = [st["stages"].get(s, {}).get("wall_s") for s in STAGES]
            cols = " ".join(f"{t:8.0f}s" if t is not None else f"{'-':>9s}" for t in times)
            lines.append(f"{cell.name:32s} {label:8s} {cols}")
        return "\n".join(lines)

    def run(self, cells: Sequence[Cell]) -> None:
        for cell in cells:
            print(self.status(cells, cell), file=sys.stderr, flush=True)
            self.run_cell(cell)
        print(self.status(cells, None), file=sys.stderr, flush=True)
        results = self.workdir / "results"
        if results.is_dir() and any(results.glob("*.json")):
            out = leaderboard.write(results, self.workdir / "leaderboard.md")
            print(f"wrote {out}")


def reproduce(
    recipe: str | Path,
    *,
    workdir: str | Path | None = None,
    only: Sequence[str] = (),
    workers: int = 1,
    progress: bool = True,
    stop_after: str | None = None,
) -> Path:
    """Run (or finish) a recipe's cells; returns the work directory. ``stop_after``: end
    each cell after that stage (``collect``, ``train`` or ``select``)."""
    if stop_after is not None and stop_after not in STAGES[:-1]:
        raise RecipeError(f"stop_after must be one of {list(STAGES[:-1])}, got {stop_after!r}")
    r = load_recipe(recipe)
    cells = list(r.cells)
    if only:
        names = {c.name for c in cells}
        unknown = sorted(set(only) - names)
        if unknown:
            raise RecipeError(
                f"--only {unknown}: not cells of {recipe}; its cells: {sorted(names)}"
            )
        cells = [c for c in cells if c.name in set(only)]
    wd = Path(workdir) if workdir is not None else Path("runs") / "reproduce" / r.name
    wd.mkdir(parents=True, exist_ok=True)
    Runner(r, wd, workers, progress, stop_after).run(cells)
    return wd
