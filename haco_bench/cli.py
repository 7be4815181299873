"""`haco-bench` command line: list-envs, view, demo, collect, train, evaluate, leaderboard."""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from haco_bench.registration import resolve_task

# The trainer lives in the policy package: reached through a string entry point, so that
# nothing in haco_bench imports haco_policy.
TRAIN_ENTRY_POINT = "haco_policy.train:main"


def _list_envs(args: argparse.Namespace) -> int:
    from haco_bench.registration import registered_tasks

    for env_id, info in registered_tasks().items():
        print(f"{env_id:32s} {info['max_episode_steps']:5d} steps  {info['instruction']}")
    return 0


def _view(args: argparse.Namespace) -> int:
    name = resolve_task(args.task)  # an unknown task is a one-line error, not a traceback
    from haco_bench.dm_env_adapter import launch_viewer

    launch_viewer(name)
    return 0


def _demo(args: argparse.Namespace) -> int:
    from haco_bench.demo import run_demo

    return run_demo(out=args.out, policy=args.policy, episodes=args.episodes)


def _collect(args: argparse.Namespace) -> int:
    from haco_bench.collect import collect
    from haco_bench.collect.takeover import TakeoverRule

    command = ["haco-bench", "collect", "--task", args.task, "--episodes", str(args.episodes)]
    command += ["--out", args.out, "--workers", str(args.workers), "--mode", args.mode]
    command += ["--keep-failures"] * args.keep_failures + ["--no-images"] * args.no_images
    command += ["--image-size", str(args.image_size)]
    command += [] if args.max_steps is None else ["--max-steps", str(args.max_steps)]
    noise = args.action_noise
    command += [] if noise is None else ["--action-noise", *map(str, noise)]
    command += [] if args.takeover is None else ["--takeover", args.takeover]
    command += ["--takeover-at", args.takeover_at] if args.takeover_at != "press-end" else []
    command += [] if args.seed_start is None else ["--seed-start", str(args.seed_start)]
    try:
        res = collect(
            args.task,
            args.episodes,
            args.out,
            workers=args.workers,
            mode=args.mode,
            keep_failures=args.keep_failures,
            images=not args.no_images,
            image_size=args.image_size,
            max_steps=args.max_steps,
            noise=noise,
            takeover=args.takeover,
            takeover_rule=TakeoverRule(at_press_start=args.takeover_at == "press-start"),
            seed_start=args.seed_start,
            progress=not args.no_progress,
            command=command,
        )
    except KeyboardInterrupt:
        print("haco-bench: interrupted; rerun the same command to resume", file=sys.stderr)
        return 130
    print(
        f"{res.root}: {res.attempts} attempts ({res.new_attempts} new), {res.successes} "
        f"successful, {res.episodes} episodes, {res.frames} frames, {res.wall_s:.1f} s"
    )
    return 0


def _default_out(policy: str, task: str) -> str:
    from haco_bench.eval.runner import policy_name

    safe = lambda x: "".join(c if c.isalnum() or c in "-_." else "_" for c in x)  # noqa: E731
    return f"eval_out/{safe(policy_name(policy))}__{safe(task.replace('HACo/', ''))}.json"


def _inference_overrides(items: list[str] | None) -> dict[str, float] | None:
    """``["noise_scale=0.5", "execute_steps=5"]`` -> {name: int or float}; EvalError if malformed."""
    from haco_bench.eval import EvalError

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


def _evaluate(args: argparse.Namespace) -> int:
    from haco_bench.eval import evaluate
    from haco_bench.eval.report import format_table

    out = args.out or _default_out(args.policy, args.task)
    command = ["haco-bench", "evaluate", "--policy", args.policy, "--task", args.task]
    command += ["--episodes", str(args.episodes), "--workers", str(args.workers), "--out", out]
    command += [] if args.seed is None else ["--seed", str(args.seed)]
    command += ["--video", str(args.video)] * bool(args.video) + ["--plots"] * args.plots
    command += [] if args.device == "cpu" else ["--device", args.device]
    command += [] if args.backend == "process" else ["--backend", args.backend]
    command += [] if args.images is None else ["--images" if args.images else "--no-images"]
    command += [] if args.max_steps is None else ["--max-steps", str(args.max_steps)]
    command += [] if args.image_size == 128 else ["--image-size", str(args.image_size)]
    command += [] if args.name is None else ["--name", args.name]
    for item in args.inference or ():
        command += ["--inference", item]
    try:
        inference = _inference_overrides(args.inference)
        result = evaluate(
            args.policy,
            args.task,
            episodes=args.episodes,
            seed=args.seed,
            workers=args.workers,
            out=out,
            video=args.video,
            plots=args.plots,
            device=args.device,
            backend=args.backend,
            images=args.images,
            image_size=args.image_size,
            max_steps=args.max_steps,
            name=args.name,
            progress=not args.no_progress,
            command=command,
            inference=inference,
        )
    except KeyboardInterrupt:
        print("haco-bench: interrupted; rerun the same command to resume", file=sys.stderr)
        return 130
    print(format_table(result))
    print(f"wrote {out} ({result['provenance']['wall_s']:.0f} s)")
    return 0


def _leaderboard(args: argparse.Namespace) -> int:
    from pathlib import Path

    from haco_bench.eval import leaderboard

    root = Path(args.dir) if args.dir else leaderboard.default_dir()
    results, page = root / "results", root / "README.md"
    text = leaderboard.render(results)
    if args.check:
        if not page.is_file() or page.read_text() != text:
            print(f"haco-bench: {page} is out of date; run haco-bench leaderboard", file=sys.stderr)
            return 1
        print(f"{page} is up to date with {results}")
        return 0
    leaderboard.write(results, page)
    print(f"wrote {page} from {len(list(results.glob('*.json')))} result files in {results}")
    return 0


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["train"]:  # its own parser (haco_policy.train): options pass through
        module, _, name = TRAIN_ENTRY_POINT.partition(":")
        return getattr(importlib.import_module(module), name)(argv[1:])
    parser = argparse.ArgumentParser(prog="haco-bench", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("list-envs", help="print the registered tasks and their instructions")
    p.set_defaults(func=_list_envs)
    p = sub.add_parser("view", help="open dm-control's interactive viewer on a task")
    p.add_argument("--task", required=True, help="task id, e.g. UnscrewCap-v0")
    p.set_defaults(func=_view)
    p = sub.add_parser(
        "demo", help="evaluate the bundled HACo policy on UnscrewCap (table, video, plots)"
    )
    p.add_argument("--out", default="demo_out", help="output directory")
    p.add_argument("--policy", default=None, help="another policy spec (default: the bundled one)")
    p.add_argument("--episodes", type=int, default=4, help="episodes (default 4)")
    p.set_defaults(func=_demo)
    p = sub.add_parser(
        "collect",
        help="record expert episodes into a LeRobot v3 dataset (resumable)",
        description="Record N expert attempts (seed collect_seed_start + i for attempt i) "
        "into a LeRobot v3 dataset; successes are kept unless --keep-failures. Rerun the "
        "same command to resume an interrupted collection.",
    )
    p.add_argument("--task", required=True, help="task id, e.g. UnscrewCap-v0")
    p.add_argument("--episodes", type=int, required=True, help="attempts in total (N)")
    p.add_argument("--out", required=True, help="dataset directory (new, or one to resume)")
    p.add_argument("--workers", type=int, default=1, help="worker processes (default 1)")
    p.add_argument("--mode", choices=["expert", "expert-nominal"], default="expert",
                   help="commands executed: compliant (expert) or nominal")  # fmt: skip
    p.add_argument("--keep-failures", action="store_true", help="also keep failed attempts")
    p.add_argument("--no-images", action="store_true", help="record no camera images")
    p.add_argument("--image-size", type=int, default=128, help="camera image side (px)")
    p.add_argument("--max-steps", type=int, default=None,
                   help="cap on steps per episode (default: the task's max_episode_steps)")  # fmt: skip
    p.add_argument("--action-noise", type=float, nargs=2, default=None, metavar=("ARM_M", "HAND_RAD"),
                   help="DART-style noise on the executed commands: std of the EE positions (m) "
                        "and hand joint targets (rad); the recorded action stays the expert's")  # fmt: skip
    p.add_argument("--takeover", default=None, metavar="POLICY",
                   help="DAgger-style: POLICY (a checkpoint directory) drives each attempt until "
                        "a seeded takeover step, then the expert continues and only its steps "
                        "are recorded (haco_bench.collect.takeover)")  # fmt: skip
    p.add_argument("--takeover-at", choices=["press-end", "press-start"], default="press-end",
                   help="after the release, take over at the end of the policy's first press "
                        "and lift, or 10 steps into it and finish that sweep, then lift")  # fmt: skip
    p.add_argument("--seed-start", type=int, default=None, metavar="S",
                   help="attempt i uses seed S + i (default: the task's collect_seed_start); "
                        "must not reach the task's eval seeds")  # fmt: skip
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_collect)
    sub.add_parser(
        "train",
        help="train a policy on a dataset (haco-bench train --help)",
        add_help=False,
    )
    p = sub.add_parser(
        "evaluate",
        help="evaluate a policy on fixed eval seeds; writes a result JSON and prints a table",
        description="Evaluate a policy on N episodes per task (seed eval_seed_start + i of "
        "each task spec, or --seed + i), in parallel worker processes; results are the same "
        "whatever --workers. Writes the result JSON (schema haco-bench/eval-result v1) and "
        "artifacts next to it; rerun the same command to resume an interrupted run.",
    )
    p.add_argument("--policy", required=True,
                   help="checkpoint directory, expert, expert-nominal, random, or module:factory")  # fmt: skip
    p.add_argument("--task", default="all", help="task id, comma-separated ids, or all (default)")
    p.add_argument("--episodes", type=int, default=20, help="episodes per task (default 20)")
    p.add_argument("--seed", type=int, default=None,
                   help="first seed (default: each task's eval_seed_start)")  # fmt: skip
    p.add_argument("--workers", type=int, default=min(os.cpu_count() or 1, 8),
                   help="worker processes (default: CPU count, at most 8)")  # fmt: skip
    p.add_argument("--out", default=None,
                   help="result JSON (default eval_out/<policy>__<task>.json)")  # fmt: skip
    p.add_argument("--video", type=int, default=0, metavar="K",
                   help="write mp4s of the first K episodes of each task")  # fmt: skip
    p.add_argument("--plots", action="store_true", help="write a force/torque PNG per episode")
    p.add_argument("--device", default="cpu", help="cpu (default) or cuda, for learned policies")
    p.add_argument("--backend", choices=["process", "ray"], default="process",
                   help="worker processes (default) or Ray tasks (optional ray extra)")  # fmt: skip
    g = p.add_mutually_exclusive_group()
    g.add_argument("--images", dest="images", action="store_true", default=None,
                   help="cameras on (default for checkpoints and factories)")  # fmt: skip
    g.add_argument("--no-images", dest="images", action="store_false",
                   help="cameras off (default for expert, expert-nominal, random)")  # fmt: skip
    p.add_argument("--image-size", type=int, default=128, help="camera image side (px)")
    p.add_argument("--max-steps", type=int, default=None, help="cap on steps per episode")
    p.add_argument("--name", default=None, help="policy name in tables (default: the spec)")
    p.add_argument("--inference", action="append", metavar="NAME=NUMBER",
                   help="override a checkpoint's inference setting (repeatable), e.g. "
                   "noise_scale=0.5 or execute_steps=5; kept in the result's settings")  # fmt: skip
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_evaluate)
    p = sub.add_parser(
        "leaderboard",
        help="regenerate leaderboards/README.md from leaderboards/results/*.json",
    )
    p.add_argument("--dir", default=None, help="leaderboard directory (default: leaderboards/)")
    p.add_argument("--check", action="store_true",
                   help="exit 1 if README.md differs from what the results give")  # fmt: skip
    p.set_defaults(func=_leaderboard)
    args = parser.parse_args(argv)
    from haco_bench.errors import HacoError

    try:
        return args.func(args)
    except HacoError as err:
        print(f"haco-bench: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
