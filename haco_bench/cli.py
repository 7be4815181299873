"""`haco-bench` command line: list-envs, view, demo."""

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
    args = parser.parse_args(argv)
    from haco_bench.errors import HacoError

    try:
        return args.func(args)
    except HacoError as err:
        print(f"haco-bench: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
