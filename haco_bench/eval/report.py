"""Plain-text tables of an evaluation result (what `haco-bench evaluate` prints)."""

from __future__ import annotations

from typing import Any


def failures_text(failures: dict[str, int]) -> str:
    return ", ".join(f"{k} {v}" for k, v in failures.items()) or "-"


def format_table(result: dict[str, Any]) -> str:
    s = result["settings"]
    seeds = "each task's eval seeds" if s["seed"] is None else f"seeds from {s['seed']}"
    head = ("task", "success", "rate", "95% CI", "mean F N", "peak F N", "excess N·s", "length")
    fmt = "{:22s} {:>8s} {:>5s} {:>12s} {:>8s} {:>8s} {:>10s} {:>6s}  {}"
    lines = [
        f"{result['policy']['name']}: {s['episodes']} episodes per task, {seeds}, "
        f"{'cameras on' if s['images'] else 'no cameras'}",
        fmt.format(*head, "failures"),
    ]
    for env_id, task in result["tasks"].items():
        m = task["summary"]
        lo, hi = m["ci95"]
        lines.append(
            fmt.format(
                env_id.removeprefix("HACo/"),
                f"{m['successes']}/{m['episodes']}",
                f"{m['rate']:.2f}",
                f"[{lo:.2f}, {hi:.2f}]",
                f"{m['mean_force_n']:.2f}",
                f"{m['peak_force_n']:.2f}",
                f"{m['excess_force_ns']:.2f}",
                f"{m['mean_steps']:.0f}",
                failures_text(m["failures"]),
            )  # fmt: skip
        )
    if len(result["tasks"]) > 1:
        lines.append(fmt.format("mean", "", f"{result['mean_rate']:.2f}", *[""] * 6))
    lines.append(
        "forces: mean over contact-active pad readings (> 0.05 N); excess: integral of the "
        "force above the task's safe force, per episode"
    )
    return "\n".join(lines)
