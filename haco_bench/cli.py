"""`haco-bench` command line: list-envs, view, demo, collect."""

from __future__ import annotations

import argparse
import sys


def _list_envs(args: argparse.Namespace) -> int:
    from haco_bench.registration import registered_tasks

    for env_id, info in registered_tasks().items():
        print(f"{env_id:32s} {info['max_episode_steps']:5d} steps  {info['instruction']}")
    return 0


def _resolve_task(task: str) -> str:
    """Accept 'HACo/UnscrewCap-v0', 'UnscrewCap-v0' or 'unscrew_cap'; return the task name."""
    from haco_bench.errors import UnknownTask
    from haco_bench.registration import registered_tasks

    tasks = registered_tasks()
    for env_id, info in tasks.items():
        if task in (env_id, env_id.removeprefix("HACo/"), info["task"]):
            return info["task"]
    raise UnknownTask(f"unknown task {task!r}; registered: {sorted(tasks)}")


def _view(args: argparse.Namespace) -> int:
    name = _resolve_task(args.task)  # an unknown task is a one-line error, not a traceback
    from haco_bench.dm_env_adapter import launch_viewer

    launch_viewer(name)
    return 0


def _demo(args: argparse.Namespace) -> int:
    from haco_bench.demo import run_demo

    return run_demo(out=args.out)


def _collect(args: argparse.Namespace) -> int:
    from haco_bench.collect import collect

    command = ["haco-bench", "collect", "--task", args.task, "--episodes", str(args.episodes)]
    command += ["--out", args.out, "--workers", str(args.workers), "--mode", args.mode]
    command += ["--keep-failures"] * args.keep_failures + ["--no-images"] * args.no_images
    command += ["--image-size", str(args.image_size)]
    command += [] if args.max_steps is None else ["--max-steps", str(args.max_steps)]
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


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="haco-bench", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("list-envs", help="print the registered tasks and their instructions")
    p.set_defaults(func=_list_envs)
    p = sub.add_parser("view", help="open dm-control's interactive viewer on a task")
    p.add_argument("--task", required=True, help="task id, e.g. UnscrewCap-v0")
    p.set_defaults(func=_view)
    p = sub.add_parser("demo", help="run the bundled demo and write its artifacts")
    p.add_argument("--out", default="demo_out", help="output directory")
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
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_collect)
    args = parser.parse_args(argv)
    from haco_bench.errors import HacoError

    try:
        return args.func(args)
    except HacoError as err:
        print(f"haco-bench: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
