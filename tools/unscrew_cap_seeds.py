"""Which UnscrewCap episodes fail? Success against each seed's randomised scene.

Every UnscrewCap reset draws the bottle's position, yaw, wall radius, mass, surface
friction and cap tightness from the episode seed (``[randomization]`` in
``tasks/unscrew_cap.toml``). This script reads those draws back (a reset per seed, no
cameras) and sets them against outcomes:
- for each result JSON (``haco-bench evaluate --out``), success by wall-radius bin;
- with two or more results on the same seeds, each seed's success count over all of
  them, its correlation with every drawn parameter, and the seeds that fail in all;
- for each collected dataset (``--dataset``), the kept attempts by radius bin (from its
  ``meta/collect_state.json``: which expert attempts succeeded).

    python benchmarks/unscrew_cap_seeds.py A.json B.json --dataset data/unscrew_cap_dart
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import haco_bench  # noqa: E402, F401  (pins the CPU kernels before numpy loads)

# isort: split
import numpy as np  # noqa: E402

from haco_bench.eval.schema import load_result  # noqa: E402
from haco_bench.registration import make_env  # noqa: E402
from haco_bench.tasks.unscrew_cap import yaw_rad  # noqa: E402

ENV_ID = "HACo/UnscrewCap-v0"
PARAMS = ("x_mm", "y_mm", "yaw_deg", "radius_mm", "mass_kg", "friction", "tightness_nm")
EDGES_MM = (30.0, 32.0, 34.0, 36.0)  # radius bins; the draws span 30.4-35.6 mm


def seed_params(seeds) -> dict[int, dict[str, float]]:
    """{seed: the scene its reset draws} for UnscrewCap."""
    env = make_env("unscrew_cap", cameras=())
    out = {}
    try:
        for s in sorted(set(int(s) for s in seeds)):
            env.reset(seed=s)
            base = env.unwrapped
            t, m, d = base.task, base.model, base.data
            out[s] = {
                "x_mm": 1000 * float(d.xpos[t.bottle][0]),
                "y_mm": 1000 * float(d.xpos[t.bottle][1]),
                "yaw_deg": float(np.degrees(yaw_rad(d.xmat[t.bottle]))),
                "radius_mm": 1000 * float(m.geom_size[t.wall, 0]),
                "mass_kg": float(m.body_mass[t.bottle]),
                "friction": float(m.geom_friction[t.object_geoms[0], 0]),
                "tightness_nm": float(m.dof_frictionloss[t.hinge_dof]),
            }
    finally:
        env.close()
    return out


def by_bin(
    radius_mm: np.ndarray, ok: np.ndarray, edges=EDGES_MM
) -> list[tuple[float, float, int, int]]:
    """(lo, hi, successes, episodes) per radius bin [lo, hi)."""
    return [
        (lo, hi, int(ok[m].sum()), int(m.sum()))
        for lo, hi in zip(edges[:-1], edges[1:], strict=True)
        for m in [(radius_mm >= lo) & (radius_mm < hi)]
    ]


def result_outcomes(path: str | Path) -> dict[int, bool]:
    """{seed: success} of a result JSON's UnscrewCap episodes."""
    result = load_result(path)
    if ENV_ID not in result["tasks"]:
        raise SystemExit(f"{path}: no {ENV_ID} episodes")
    return {int(e["seed"]): bool(e["success"]) for e in result["tasks"][ENV_ID]["episodes"]}


def dataset_outcomes(root: str | Path) -> dict[int, bool]:
    """{seed: kept} of a collection's attempts."""
    state = Path(root) / "meta" / "collect_state.json"
    if not state.is_file():
        raise SystemExit(f"{root}: no meta/collect_state.json (not a haco-bench collection)")
    return {int(a["seed"]): bool(a["success"]) for a in json.loads(state.read_text())["attempts"]}


def _bins_line(name: str, outcomes: dict[int, bool], params: dict[int, dict[str, float]]) -> str:
    seeds = sorted(outcomes)
    r = np.array([params[s]["radius_mm"] for s in seeds])
    ok = np.array([outcomes[s] for s in seeds])
    cells = [f"{lo:.0f}-{hi:.0f} mm {k}/{n}" for lo, hi, k, n in by_bin(r, ok)]
    return f"{name}: {ok.sum()}/{len(ok)};  by radius: " + ", ".join(cells)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("results", nargs="*", help="result JSONs (haco-bench evaluate --out)")
    ap.add_argument("--dataset", nargs="*", default=[], help="collected dataset directories")
    args = ap.parse_args()
    if not args.results and not args.dataset:
        ap.error("give at least one result JSON or --dataset")
    runs = {p: result_outcomes(p) for p in args.results}
    sets = {p: dataset_outcomes(p) for p in args.dataset}
    params = seed_params({s for o in (*runs.values(), *sets.values()) for s in o})
    for name, outcomes in (*runs.items(), *sets.items()):
        print(_bins_line(name, outcomes, params))
    if len(runs) >= 2:
        common = sorted(set.intersection(*(set(o) for o in runs.values())))
        if len(common) < 3:
            raise SystemExit(
                f"\nonly {len(common)} seeds are in all {len(runs)} results: no correlation"
            )
        count = np.array([sum(o[s] for o in runs.values()) for s in common], float)
        print(f"\n{len(common)} seeds in all {len(runs)} results; per-seed success count against:")
        for p in PARAMS:
            v = np.array([params[s][p] for s in common])
            c = np.corrcoef(v, count)[0, 1] if count.std() > 0 and v.std() > 0 else float("nan")
            print(f"  {p:13s} r = {c:+.2f}")
        never = [s for s, c in zip(common, count, strict=True) if c == 0]
        print(f"failed in all {len(runs)}: {len(never)} seeds")
        for s in never:
            print(f"  {s}: radius {params[s]['radius_mm']:.1f} mm")


if __name__ == "__main__":
    main()
