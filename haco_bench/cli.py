"""`haco-bench` commands: list-envs, view, demo, collect, train, evaluate, serve, leaderboard,
reproduce.

The flags of collect, train, evaluate and serve are generated from their argument
dataclasses (`CollectArgs`, `TrainArgs`, `EvalArgs`, `ServeArgs`: one flag per field, its
docstring the help), and the command line recorded in provenance is rebuilt from the
parsed dataclass. Nothing in the package imports this module.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import sys
import textwrap
import types
import typing
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, Literal

from haco_bench.collect import collect
from haco_bench.collect.runner import CollectArgs
from haco_bench.errors import HacoError
from haco_bench.eval import evaluate, leaderboard
from haco_bench.eval.report import format_table
from haco_bench.eval.runner import EvalArgs
from haco_bench.policies import TRAIN_ARGS, TRAIN_RUN, entry_point
from haco_bench.registration import registered_tasks, resolve_task
from haco_bench.reproduce import STAGES, reproduce
from haco_bench.serving.server import ServeArgs, serve


# ------------------------------------------------------------- dataclass -> flags
def field_docs(cls: type) -> dict[str, str]:
    """The docstring under each field of dataclass ``cls`` (attribute docstrings), one line."""
    tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    body = tree.body[0].body  # type: ignore[attr-defined]
    docs = {}
    for node, nxt in zip(body, body[1:], strict=False):
        if (
            isinstance(node, ast.AnnAssign)
            and isinstance(node.target, ast.Name)
            and isinstance(nxt, ast.Expr)
            and isinstance(nxt.value, ast.Constant)
            and isinstance(nxt.value.value, str)
        ):
            docs[node.target.id] = " ".join(nxt.value.value.split())
    return docs


def _flag(f: dataclasses.Field) -> str:
    return f.metadata.get("flag", "--" + f.name.replace("_", "-"))


def _no_flag(f: dataclasses.Field) -> str:
    return "--no-" + _flag(f).removeprefix("--")


def _base_type(tp: Any) -> Any:
    """The type without ``| None`` (a union of several types stays as it is)."""
    if isinstance(tp, types.UnionType) or typing.get_origin(tp) is typing.Union:
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        return args[0] if len(args) == 1 else tp
    return tp


def add_flags(parser: argparse.ArgumentParser, cls: type) -> None:
    """One flag per field of dataclass ``cls``: required without a default; a bool default
    False gives ``--x``, default True ``--no-x`` (its docstring says what the field turns
    on, the flag turns it off), default None both; ``Literal`` gives
    choices, ``tuple[float, float]`` two values; ``metadata`` may set flag, metavar, nargs,
    type and action."""
    hints = typing.get_type_hints(cls)
    docs = field_docs(cls)
    for f in dataclasses.fields(cls):
        meta = dict(f.metadata)
        tp = _base_type(hints[f.name])
        required = f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
        default = None if required else f.default
        help_ = docs.get(f.name)
        if help_ is None:
            raise TypeError(f"{cls.__name__}.{f.name} has no docstring: every flag needs a help")
        if tp is bool:
            if default is None:
                g = parser.add_mutually_exclusive_group()
                g.add_argument(_flag(f), dest=f.name, action="store_const", const=True, help=help_)
                g.add_argument(_no_flag(f), dest=f.name, action="store_const", const=False,
                               help=f"the opposite of {_flag(f)}")  # fmt: skip
                parser.set_defaults(**{f.name: None})
            elif default:
                parser.add_argument(_no_flag(f), dest=f.name, action="store_false",
                                    help=f"do not {help_}")  # fmt: skip
            else:
                parser.add_argument(_flag(f), dest=f.name, action="store_true", help=help_)
            continue
        kw: dict[str, Any] = {"dest": f.name, "help": help_}
        if required:
            kw["required"] = True
        else:
            kw["default"] = default
            if default is not None and default != () and "(default" not in help_:
                kw["help"] = f"{help_} (default {default})"
        if typing.get_origin(tp) is Literal:
            kw["choices"] = list(typing.get_args(tp))
        elif typing.get_origin(tp) is tuple:
            items = typing.get_args(tp)
            kw["type"] = items[0]
            if meta.get("action") != "append":
                kw["nargs"] = "+" if items[-1] is Ellipsis else len(items)
        else:
            kw["type"] = tp
        for key in ("metavar", "nargs", "type", "action"):
            if key in meta:
                kw[key] = meta[key]
        if kw.get("action") == "append":
            kw["default"] = None  # argparse appends to the default: start from none
        parser.add_argument(_flag(f), **kw)


def from_namespace(cls: type, ns: argparse.Namespace) -> Any:
    """The dataclass ``cls`` from parsed flags (lists become tuples)."""
    values = {}
    for f in dataclasses.fields(cls):
        v = getattr(ns, f.name)
        if f.metadata.get("action") == "append" and v is None:
            v = f.default
        values[f.name] = tuple(v) if isinstance(v, list) else v
    return cls(**values)


def to_argv(args: Any) -> list[str]:
    """The flags that rebuild dataclass ``args``: required fields and every field that
    differs from its default, in field order."""
    out: list[str] = []
    for f in dataclasses.fields(args):
        v = getattr(args, f.name)
        required = f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
        if not required and v == f.default:
            continue
        if isinstance(v, bool) or (v is None and isinstance(f.default, bool)):
            out.append(_flag(f) if v else _no_flag(f))
        elif f.metadata.get("action") == "append":
            for item in v:
                out += [_flag(f), str(item)]
        elif isinstance(v, list | tuple):
            out += [_flag(f), *map(str, v)]
        elif v is not None:
            out += [_flag(f), str(v)]
    return out


# ------------------------------------------------------------------------ commands
def _list_envs(args: argparse.Namespace) -> int:
    for env_id, info in registered_tasks().items():
        print(f"{env_id:32s} {info['max_episode_steps']:5d} steps  {info['instruction']}")
    return 0


def _view(args: argparse.Namespace) -> int:
    name = resolve_task(args.task)  # an unknown task is a one-line error, not a traceback
    from haco_bench.dm_env_adapter import launch_viewer  # dm-control's viewer: only here

    launch_viewer(name)
    return 0


def _demo(args: argparse.Namespace) -> int:
    from haco_bench.demo import run_demo

    return run_demo(out=args.out, policy=args.policy, episodes=args.episodes)


def _collect(args: CollectArgs) -> int:
    command = ["haco-bench", "collect", *to_argv(args)]
    res = collect(**args.collect_kwargs(), command=command)
    for note in res.notes:  # what --repair set aside
        print(note, file=sys.stderr)
    print(
        f"{res.root}: {res.attempts} attempts ({res.new_attempts} new), {res.successes} "
        f"successful, {res.episodes} episodes, {res.frames} frames, {res.wall_s:.1f} s"
    )
    return 0


def _evaluate(args: EvalArgs) -> int:
    kwargs = args.evaluate_kwargs()
    if args.out is None:  # the default output path is part of the command that reruns it
        args = dataclasses.replace(args, out=kwargs["out"])
    result = evaluate(**kwargs, command=["haco-bench", "evaluate", *to_argv(args)])
    print(format_table(result))
    print(f"wrote {kwargs['out']} ({result['provenance']['wall_s']:.0f} s)")
    return 0


def _serve(args: ServeArgs) -> int:
    serve(args)
    return 0


def _train(args: Any) -> int:
    print(entry_point(TRAIN_RUN)(args))
    return 0


def _leaderboard(args: argparse.Namespace) -> int:
    root = Path(args.dir) if args.dir else leaderboard.default_dir()
    results, page = root / "results", root / "README.md"
    text = leaderboard.render(results)  # ResultError if a summary is not what its rows give
    if args.check:
        checked = leaderboard.check_checksums(results)
        if not page.is_file() or page.read_text() != text:
            print(f"haco-bench: {page} is out of date; run haco-bench leaderboard", file=sys.stderr)
            return 1
        print(f"{page} is up to date with {results} ({checked} checkpoint checksums verified)")
        return 0
    leaderboard.write(results, page)
    print(f"wrote {page} from {len(list(results.glob('*.json')))} result files in {results}")
    return 0


def _reproduce(args: argparse.Namespace) -> int:
    only = [c for part in args.only for c in part.split(",") if c]
    wd = reproduce(args.recipe, workdir=args.workdir, only=only, workers=args.workers,
                   progress=not args.no_progress, stop_after=args.stop_after)  # fmt: skip
    what = f"stopped after {args.stop_after}" if args.stop_after else "done"
    print(f"reproduce: {args.recipe} {what} in {wd}")
    return 0


def _dataclass_command(
    sub: argparse._SubParsersAction, name: str, cls: type, run: Callable[[Any], int], help_: str
) -> None:
    doc = " ".join((cls.__doc__ or "").split())
    p = sub.add_parser(name, help=help_, description=doc)
    add_flags(p, cls)
    p.set_defaults(func=lambda ns: run(from_namespace(cls, ns)))


def build_parser(argv: Sequence[str] = ()) -> argparse.ArgumentParser:
    """The parser; ``train``'s flags are built only when ``argv`` runs train (torch loads)."""
    parser = argparse.ArgumentParser(prog="haco-bench", description=__doc__.splitlines()[0])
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
    _dataclass_command(
        sub, "collect", CollectArgs, _collect,
        "record expert episodes into a LeRobot v3 dataset (resumable)",
    )  # fmt: skip
    train_help = "train a policy on a dataset (haco-bench train --help)"
    if list(argv[:1]) == ["train"]:
        _dataclass_command(sub, "train", entry_point(TRAIN_ARGS), _train, train_help)
    else:
        sub.add_parser("train", help=train_help, add_help=False)
    _dataclass_command(
        sub, "evaluate", EvalArgs, _evaluate,
        "evaluate a policy on fixed eval seeds; writes a result JSON and prints a table",
    )  # fmt: skip
    _dataclass_command(
        sub, "serve", ServeArgs, _serve,
        "serve a policy over websockets for evaluate --policy ws://HOST:PORT (docs/serving.md)",
    )  # fmt: skip
    p = sub.add_parser(
        "leaderboard",
        help="regenerate leaderboards/README.md from leaderboards/results/*.json",
    )
    p.add_argument("--dir", default=None, help="leaderboard directory (default: leaderboards/)")
    p.add_argument("--check", action="store_true",
                   help="exit 1 if README.md differs from what the results give; also "
                        "verify each result's policy checksum against its checkpoint files "
                        "where present")  # fmt: skip
    p.set_defaults(func=_leaderboard)
    p = sub.add_parser(
        "reproduce",
        help="collect, train, select and evaluate a recipe's cells (resumable)",
        description=" ".join(
            "collect, train, select on validation seeds and evaluate once on eval seeds every "
            "cell (policy x dataset) of a recipe TOML; unchanged done cells are skipped, a "
            "killed run resumes (haco_bench.reproduce)".split()
        ),
    )
    p.add_argument("recipe", help="recipe TOML, e.g. leaderboards/recipes/table1.toml")
    p.add_argument("--only", action="append", default=[], metavar="POLICY/DATA",
                   help="run only these cells (repeatable or comma-separated)")  # fmt: skip
    p.add_argument("--workers", type=int, default=1, help="collection and evaluation workers")
    p.add_argument("--workdir", default=None,
                   help="where datasets, runs and results go (default runs/reproduce/NAME)")  # fmt: skip
    p.add_argument("--stop-after", choices=STAGES[:-1], default=None,
                   help="end each cell after this stage (select: compare settings on the "
                   "validation seeds without the eval seeds); rerun without it to finish")  # fmt: skip
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.set_defaults(func=_reproduce)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser(argv)
    try:
        args = parser.parse_args(argv)
        return args.func(args)
    except HacoError as err:
        print(f"haco-bench: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("haco-bench: interrupted; rerun the same command to resume", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
