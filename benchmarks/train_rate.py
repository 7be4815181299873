"""Training speed on a real dataset: decode time, batch sampling and optimizer steps/s, here
and in an earlier commit measured in the same run, as ratios (issue 30's yardstick).

    python benchmarks/train_rate.py --dataset DS [--policy haco] [--batch-size 32]
        [--steps 20] [--rounds 2] [--reference REV | --no-reference] [--threads 2]
        [--config JSON] [--recipe RECIPE [--recipe-policy NAME] [--reference-cell-steps N]]

- decode: `TrainingWindows` over DS (every episode decoded into memory), seconds, cold;
- reuse: the same for the next training on DS (the decoded-windows cache where the code
  has one, `haco_policy.haco.window_cache`; a full decode where it has not);
- sample: ms to draw one training batch from the decoded windows;
- train: steps/s of the real training loop (`haco_policy.train.train`: sampling, forward,
  backward, clipping, AdamW, EMA) by its own clock (the checkpoint's ``wall_s``), from a
  run of ``--warm`` steps and one of ``--warm + --steps``: the difference leaves out the
  first steps' warm-up;
- cell (with ``--recipe``): the minutes one cell's training stage takes at these rates,
  the cold decode plus the recipe's steps over steps/s. Here the training runs the
  recipe policy's setting (config, batch size, decision weight); the reference keeps its
  defaults and ``--reference-cell-steps`` (20,000: the setting of every HACo run before
  issue 30), so the ratio is the whole gain, code and setting together.

``--config JSON`` trains here with those config overrides (the reference keeps its
defaults): what one network size does to the step.

``--reference REV`` (default: e518c5c, the code before issue 30) is measured from a
temporary git worktree of REV, by this same file run with that tree first on the import
path; the two alternate round by round, so a CPU whose speed drifts slows both alike.
Each figure is the median of ``--rounds``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

import haco_policy
from haco_policy.haco.windows import TrainingWindows
from haco_policy.train import TrainArgs, open_datasets, resolve_config, train

REPO = Path(__file__).resolve().parent.parent
DEFAULT_REFERENCE = "e518c5c"


RECIPE_SETTINGS = ("config", "decision_weight")  # the recipe's settings the loop runs with


def measure(
    dataset: str, policy: str, batch: int, steps: int, warm: int, settings: dict | None = None
) -> dict[str, float]:
    """One round of the three figures, in this process (its code: whatever is imported);
    ``settings``: more `haco-bench train` settings (a config's overrides, …)."""
    settings = settings or {}
    ds = open_datasets(dataset)
    cfg = resolve_config(settings.get("config"), ds, policy)
    os.environ["HACO_WINDOWS_CACHE"] = "0"  # a cold decode
    t0 = time.perf_counter()
    windows = TrainingWindows(ds, cfg, progress=False)
    decode_s = time.perf_counter() - t0
    os.environ.pop("HACO_WINDOWS_CACHE")
    TrainingWindows(ds, cfg, progress=False)  # where there is a cache: fills it
    t0 = time.perf_counter()
    TrainingWindows(ds, cfg, progress=False)  # and reads it back
    reuse_s = time.perf_counter() - t0
    rng = np.random.default_rng(0)
    windows.sample(batch, rng)
    t0 = time.perf_counter()
    for _ in range(10):
        windows.sample(batch, rng)
    sample_ms = (time.perf_counter() - t0) / 10 * 1e3
    walls = []  # the loop's own clock (the checkpoint's wall_s): no decoding in it
    with tempfile.TemporaryDirectory() as tmp:
        for n in (warm, warm + steps):
            out = train(dataset, Path(tmp) / f"run{n}", policy=policy, steps=n,
                        batch_size=batch, checkpoint_every=10**9, progress=False,
                        **settings)  # fmt: skip
            walls.append(json.loads((Path(out) / "config.json").read_text())["extra"]["wall_s"])
    return {
        "decode_s": decode_s,
        "reuse_s": reuse_s,
        "sample_ms": sample_ms,
        "steps_per_s": steps / max(walls[1] - walls[0], 1e-9),
    }


def reference_round(tree: Path, args: argparse.Namespace) -> dict[str, float]:
    """`measure` in a subprocess that imports the reference tree's code."""
    cmd = [sys.executable, __file__, "--dataset", str(Path(args.dataset).resolve()),
           "--policy", args.policy, "--batch-size", str(args.batch_size),
           "--steps", str(args.steps), "--warm", str(args.warm), "--threads", str(args.threads),
           "--one-round"]  # fmt: skip
    env = {**os.environ, "PYTHONPATH": str(tree)}
    out = subprocess.run(cmd, cwd=tree, env=env, capture_output=True, text=True)
    if out.returncode != 0:
        tail = (out.stderr.strip().splitlines() or ["no output"])[-1]
        raise SystemExit(f"train_rate: the reference run failed: {tail}")
    r = json.loads(out.stdout.strip().splitlines()[-1])
    if Path(r.pop("root")) != tree.resolve():  # an editable install shadowing the tree
        raise SystemExit(
            f"train_rate: the reference run imported haco_policy from elsewhere than {tree}"
        )
    return r


def worktree(rev: str) -> tuple[Path, tempfile.TemporaryDirectory]:
    tmp = tempfile.TemporaryDirectory(prefix="train_rate_")
    path = Path(tmp.name) / "tree"
    r = subprocess.run(["git", "-C", str(REPO), "worktree", "add", "--detach", str(path), rev],
                       capture_output=True, text=True)  # fmt: skip
    if r.returncode != 0:
        raise SystemExit(f"train_rate: cannot check out {rev}: {r.stderr.strip().splitlines()[-1]}")
    return path, tmp


def main() -> None:
    p = argparse.ArgumentParser(
        description=__doc__.splitlines()[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--dataset", required=True, help="a haco-bench dataset directory")
    p.add_argument("--policy", default="haco", help="a policy type of `haco-bench train`")
    p.add_argument("--batch-size", type=int, help="default: haco-bench train's (or the recipe's)")
    p.add_argument("--steps", type=int, default=20, help="timed training steps per round")
    p.add_argument("--warm", type=int, default=3, help="steps of the run subtracted from it")
    p.add_argument("--rounds", type=int, default=2)
    p.add_argument("--threads", type=int, default=2, help="torch CPU threads")
    ref = p.add_mutually_exclusive_group()
    ref.add_argument("--reference", default=DEFAULT_REFERENCE, metavar="REV")
    ref.add_argument("--no-reference", action="store_true")
    p.add_argument("--config", type=json.loads, metavar="JSON",
                   help="config overrides here (e.g. a network size)")  # fmt: skip
    p.add_argument("--recipe", help="also time a cell of this recipe (its policy's setting)")
    p.add_argument("--recipe-policy", default="haco", help="the recipe's [policies.NAME]")
    p.add_argument("--reference-cell-steps", type=int, default=20_000,
                   help="the reference's training steps per cell")  # fmt: skip
    p.add_argument("--one-round", action="store_true", help=argparse.SUPPRESS)  # internal
    args = p.parse_args()
    settings, cell_steps = ({"config": args.config} if args.config else {}), None
    if args.recipe and args.config:
        raise SystemExit("train_rate: --config or --recipe (which brings its own config), not both")
    if args.recipe and args.batch_size is not None:
        raise SystemExit("train_rate: --batch-size or --recipe (which brings its own), not both")
    if args.recipe:  # here only: the reference tree may predate haco_bench.reproduce
        from haco_bench.reproduce import load_recipe

        section = load_recipe(args.recipe).policies.get(args.recipe_policy)
        if section is None:
            raise SystemExit(f"train_rate: {args.recipe} has no [policies.{args.recipe_policy}]")
        args.policy, args.batch_size = section["policy"], section.get("batch_size")
        settings = {k: section[k] for k in RECIPE_SETTINGS if k in section}
        cell_steps = section["steps"]
    if args.batch_size is None:
        args.batch_size = TrainArgs.batch_size
    torch.set_num_threads(args.threads)
    if not Path(args.dataset).is_dir():
        raise SystemExit(f"train_rate: no dataset directory {args.dataset}")
    if args.one_round:
        r = measure(args.dataset, args.policy, args.batch_size, args.steps, args.warm)
        print(json.dumps({**r, "root": str(Path(haco_policy.__file__).resolve().parent.parent)}))
        return
    tree = tmp = None
    if not args.no_reference:
        tree, tmp = worktree(args.reference)
    here, there = [], []
    try:
        for k in range(args.rounds):
            here.append(measure(args.dataset, args.policy, args.batch_size, args.steps, args.warm,
                                settings))  # fmt: skip
            if tree is not None:
                there.append(reference_round(tree, args))
            print(f"round {k + 1}/{args.rounds}: here {here[-1]}" + (f", reference {there[-1]}" if there else ""),
                  file=sys.stderr)  # fmt: skip
    finally:
        if tree is not None:
            subprocess.run(["git", "-C", str(REPO), "worktree", "remove", "--force", str(tree)],
                           capture_output=True)  # fmt: skip
            tmp.cleanup()
    med = {k: float(np.median([r[k] for r in here])) for k in here[0]}
    ds = open_datasets(args.dataset)
    print(f"train rate: {args.policy}, batch {args.batch_size}, {args.steps} timed steps, "
          f"median of {args.rounds} rounds, {torch.get_num_threads()} torch threads, "
          f"{ds.num_episodes} episodes in {args.dataset}")  # fmt: skip
    print(f"{'figure':12s} {'here':>10s}" + (f" {'reference':>10s} {'ratio':>7s}" if there else ""))
    for key, unit in (
        ("decode_s", "s"),
        ("reuse_s", "s"),
        ("sample_ms", "ms"),
        ("steps_per_s", "/s"),
    ):
        line = f"{key:12s} {med[key]:10.3f}"
        if there:
            ref_med = float(np.median([r[key] for r in there]))
            # ratio > 1 is better: time shrinks, steps/s grows
            ratio = med[key] / ref_med if key == "steps_per_s" else ref_med / med[key]
            line += f" {ref_med:10.3f} {ratio:6.2f}x"
        print(line + f"  ({unit})")
    if cell_steps is not None:
        here_min = (med["decode_s"] + cell_steps / med["steps_per_s"]) / 60
        line = f"{'cell_min':12s} {here_min:10.1f}"
        if there:
            ref = {k: float(np.median([r[k] for r in there])) for k in there[0]}
            ref_min = (ref["decode_s"] + args.reference_cell_steps / ref["steps_per_s"]) / 60
            line += f" {ref_min:10.1f} {ref_min / here_min:6.2f}x"
        print(line + f"  (min: decode + {cell_steps:,} steps here"
              + (f", {args.reference_cell_steps:,} there)" if there else ")"))  # fmt: skip
        print(f"here: [policies.{args.recipe_policy}] of {args.recipe}")
    if settings:
        print(f"here: batch {args.batch_size}, {json.dumps(settings)}")
    if there:
        print(f"reference: {args.reference}; ratios > 1 mean faster here")


if __name__ == "__main__":
    main()
