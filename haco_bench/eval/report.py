"""Plain-text tables of an evaluation result (what `haco-bench evaluate` prints)."""

from __future__ import annotations

from typing import Any


def failures_text(failures: dict[str, int]) -> str:
    return ", ".join(f"{k} {v}" for k, v in failures.items()) or "-"


def format_table(result: dict[str, Any]) -> str:
    s = result["settings"]
    seeds = "each task's eval seeds" if s["seed"] is None else f"seeds from {s['seed']}"
    lines = [
        f"{result['policy']['name']}: {s['episodes']} episodes per task, {seeds}, "
        f"{'cameras on' if s['images'] else 'no cameras'}",
        f"{'task':22s} {'success':>8s} {'rate':>5s} {'95% CI':>13s} {'mean F':>7s} "
        f"{'peak F':>7s} {'excess':>8s} {'length':>6s}  failures",
    ]
    for env_id, task in result["tasks"].items():
        m = task["summary"]
        lo, hi = m["ci95"]
        lines.append(
            f"{env_id.removeprefix('HACo/'):22s} {m['successes']:>4d}/{m['episodes']:<3d} "
            f"{m['rate']:5.2f} [{lo:4.2f}, {hi:4.2f}] {m['mean_force_n']:5.2f} N "
            f"{m['peak_force_n']:5.2f} N {m['excess_force_ns']:6.2f}Ns {m['mean_steps']:6.0f}  "
            f"{failures_text(m['failures'])}"
        )
    if len(result["tasks"]) > 1:
        lines.append(f"{'mean':22s} {'':8s} {result['mean_rate']:5.2f}")
    lines.append(
        "forces: mean over contact-active pad readings (> 0.05 N); excess: integral of the "
        "force above the task's safe force, per episode"
    )
    return "\n".join(lines)
