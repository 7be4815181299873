"""Rerun a result file's first episodes and say which rows come out bit for bit the same.

For each task in RESULT (a ``haco-bench evaluate`` JSON, e.g. a leaderboard row), its
first ``--episodes`` seeds are evaluated again with the file's policy and settings
(cameras, image size, episode cap, inference overrides), and each new row is set against
the file's on every field but wall time and artifact paths. Prints the machine and CPU
kernels (``haco_bench.kernels``) of the file and of this run; exits 1 when a row differs.
This is how to check that rows travel between machines: run it from the commit the file
names. ``--against NEW`` runs nothing: it sets every row of RESULT against NEW's (a rerun
of the same row made by its own command), the same way.

    python benchmarks/reproduce_rows.py leaderboards/results/haco.json --episodes 4
    python benchmarks/reproduce_rows.py leaderboards/results/haco.json --against rerun/haco.json
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

from haco_bench.errors import HacoError
from haco_bench.eval.runner import evaluate
from haco_bench.eval.schema import load_result
from haco_bench.kernels import describe
from haco_bench.provenance import base

IGNORED = ("wall_s", "artifacts")  # timing, and paths next to each result file


def machine(prov: dict) -> str:
    git = (prov.get("git") or {}).get("sha") or "no git"
    return f"{prov.get('cpu')}, {describe(prov.get('kernels'))}, git {git[:10]}"


def compare(result: Path, episodes: int, workers: int) -> int:
    """Print each rerun row's verdict; the exit status (0: all identical, 1: not)."""
    old = load_result(result)
    s = old["settings"]
    print(f"file: {machine(old['provenance'])}")
    print(f"here: {machine(base('reproduce_rows', []))}")
    verdicts = []
    with tempfile.TemporaryDirectory() as tmp:
        for env_id, task in old["tasks"].items():
            n = min(episodes, len(task["episodes"]))
            new = evaluate(
                old["policy"]["spec"], env_id, episodes=n, seed=task["seeds"][0],
                workers=workers, out=Path(tmp) / "r.json", images=s["images"],
                image_size=s["image_size"], max_steps=s["max_steps"], device=s["device"],
                inference=s.get("inference"), progress=False,
                sensor_dropout=s.get("sensor_dropout", 0.0),
                sensor_noise=s.get("sensor_noise", "off"),
            )  # fmt: skip
            verdicts += _rows(env_id, task["episodes"][:n], new["tasks"][env_id]["episodes"])
    return _report(verdicts)


def compare_files(result: Path, against: Path) -> int:
    """`compare` of RESULT's rows with those of an existing rerun AGAINST (nothing run)."""
    old, new = load_result(result), load_result(against)
    print(f"file: {machine(old['provenance'])}")
    print(f"against: {machine(new['provenance'])}")
    for key in ("sensor_dropout", "sensor_noise", "images", "image_size", "max_steps"):
        if old["settings"].get(key) != new["settings"].get(key):
            raise HacoError(f"{against} was run with another {key} than {result}")
    verdicts = []
    for env_id, task in old["tasks"].items():
        if env_id not in new["tasks"]:
            raise HacoError(f"{against} has no rows for {env_id}")
        verdicts += _rows(env_id, task["episodes"], new["tasks"][env_id]["episodes"])
    return _report(verdicts)


def _rows(env_id: str, rows: list[dict], reruns: list[dict]) -> list[bool]:
    if len(rows) != len(reruns):
        raise HacoError(f"{env_id}: {len(rows)} rows against {len(reruns)}")
    out = []
    for a, b in zip(rows, reruns, strict=True):
        fields = [*a, *(f for f in b if f not in a)]
        diff = [f for f in fields if f not in IGNORED and a.get(f) != b.get(f)]
        out.append(not diff)
        verdict = (
            "identical"
            if not diff
            else "differs: " + ", ".join(f"{f} {a.get(f)} -> {b.get(f)}" for f in diff[:3])
        )
        print(f"{env_id} seed {a['seed']}: {verdict}")
    return out


def _report(verdicts: list[bool]) -> int:
    print(f"{sum(verdicts)}/{len(verdicts)} rows bit-identical")
    return 0 if all(verdicts) else 1


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="reproduce_rows.py", description=__doc__.splitlines()[0])
    p.add_argument("result", type=Path, help="a haco-bench evaluate result JSON")
    p.add_argument("--episodes", type=int, default=4, help="first N episodes of each task")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument(
        "--against", type=Path, metavar="NEW", help="compare with this rerun; run nothing"
    )
    args = p.parse_args(argv)
    try:
        if args.against is not None:
            return compare_files(args.result, args.against)
        return compare(args.result, args.episodes, args.workers)
    except HacoError as err:  # a corrupt file, a policy that no longer loads: one line
        print(f"reproduce_rows: error: {err}", file=sys.stderr)
        return 2
