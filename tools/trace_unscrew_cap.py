"""Trace one UnscrewCap episode step by step: presses, the release, lift attempts.

The episode is the one ``haco-bench evaluate --seed SEED --episodes 1`` runs for POLICY
(the same env, the same seeding order: numpy's and torch's global generators, then the
env reset, then the policy), so a failure in a result JSON can be replayed and read.
Cameras are on at ``--image-size`` (evaluate's default, 128: a learned policy's
trajectory depends on it).

Every ``--every`` steps a line gives the thread state, turns, the right hand's yaw psi
(``motions.hand_yaw``: a sweep runs it from 0 to about 3 rad), its EE height, the right
index/middle pad midpoint's horizontal offset from the cap axis and its height above the
cap's origin, both pads' forces, and the index/middle MCP_AA commands (a scissor spread
for the lift drives them apart, index below -0.1 rad). The summary lists every press of
the cap (index + middle pad force above 1 N, gaps up to 2 steps) with whether the thread
held when it began, its median EE height and pad forces, and every lift attempt (a
spread) with the lowest pad height it reached and the largest offset from the cap while
spread, and the left brace: how far the left index and middle pads sit from the bottle's
axis (against its radius), how often both hold the ring, and how far the bottle turned
(an unbraced bottle turns with the cap). The expert's free sweep, for instance, presses
about 3 mm lower than its threaded sweeps, with the index pad nearly slack; its grasp
closes with the pads at the cap's origin height, on its axis.

    python benchmarks/trace_unscrew_cap.py --policy assets/policies/haco-unscrew-cap --seed 500000
    python benchmarks/trace_unscrew_cap.py --policy expert --seed 500000 --every 0

``--plans K`` (a HACo checkpoint): from the release on, a line at every replan gives the
step of the new chunk at which its lift (the scissor spread) begins, in the chunk the
policy plans with its committed RTC prefix and in K chunks a second copy of the policy
samples from the same observation without a prefix ('-': no lift in that chunk).
"""

from __future__ import annotations

import argparse
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import haco_bench  # noqa: E402, F401  (pins the CPU kernels before numpy loads)

# isort: split
import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from haco_bench.eval.runner import inference_overrides  # noqa: E402
from haco_bench.expert.plans.unscrew_cap import hand_yaw  # noqa: E402
from haco_bench.policies import policy_kwargs, start_episode  # noqa: E402
from haco_bench.registration import TIMEOUT, make_env  # noqa: E402
from haco_bench.sim import constants as C  # noqa: E402
from haco_bench.tasks.unscrew_cap import yaw_rad  # noqa: E402
from haco_policy import load_policy  # noqa: E402

R_INDEX, R_MIDDLE = 6, 7  # right index / middle in C.PAD_GEOMS order
L_INDEX, L_MIDDLE = 1, 2  # the left ones (the brace on the bottle's wall-top ring)
BRACED_STEP = 100  # the brace is set by then (the expert's takes about 45 steps)
BRACE_N = 0.5  # a left pad above this force holds the ring
AA_INDEX, AA_MIDDLE = 40 + 6, 40 + 10  # their MCP_AA targets inside the action
SPREAD_RAD = -0.1  # index MCP_AA command below this: a scissor spread (the lift)
PRESS_N = 1.0  # index + middle pad force above this: the hand presses the cap
GAP_STEPS = 2  # a press survives force dips this long


def segments(flags: np.ndarray, gap: int) -> list[tuple[int, int]]:
    """(start, end) index pairs (end inclusive) of the True runs, bridging gaps <= gap."""
    runs: list[list[int]] = []
    for t in np.flatnonzero(flags):
        if runs and t - runs[-1][1] <= gap + 1:
            runs[-1][1] = int(t)
        else:
            runs.append([int(t), int(t)])
    return [(a, b) for a, b in runs]


def lift_step(chunk: np.ndarray) -> int | None:
    """The first step of ``chunk`` (H, 62) whose index MCP_AA command spreads (the lift)."""
    steps = np.flatnonzero(chunk[:, AA_INDEX] < SPREAD_RAD)
    return int(steps[0]) if len(steps) else None


def trace(
    policy: str, seed: int, inference: dict | None, image_size: int, every: int, plans: int = 0
) -> dict:
    env = make_env("unscrew_cap", C.CAMERAS, image_size, None)
    base = env.unwrapped
    task = base.task
    sites = [
        mujoco.mj_name2id(base.model, mujoco.mjtObj.mjOBJ_SITE, C.PAD_SITES[k])
        for k in (R_INDEX, R_MIDDLE)
    ]
    left = [
        mujoco.mj_name2id(base.model, mujoco.mjtObj.mjOBJ_SITE, C.PAD_SITES[k])
        for k in (L_INDEX, L_MIDDLE)
    ]
    over = tuple(sorted((inference or {}).items()))
    obs, info, pol = start_episode(env, seed, policy, "cpu", over)
    side = None
    if plans and not hasattr(pol, "last_plan"):
        raise SystemExit(f"--plans needs a HACo checkpoint, not {policy!r}")
    if plans:  # a second copy, seeded apart, samples prefix-free chunks beside the run
        side = load_policy(policy, env=env, **policy_kwargs(policy, seed + 1, "cpu", over))
        side.reset()
    rows, brace, release, failure, success = [], [], None, None, False
    plan_rows = []
    for t in range(base.task.spec.max_episode_steps):
        before = getattr(pol, "last_plan", None)
        action = pol.act(obs)
        if side is not None and release is not None and pol.last_plan is not before:
            free = [lift_step(side.predict_chunk(obs)) for _ in range(plans)]
            plan_rows.append((t, lift_step(pol.last_plan), free))
            show = lambda s: "-" if s is None else str(s)  # noqa: E731
            print(f"{t:4d} replan: lift at chunk step {show(plan_rows[-1][1]):>2} with the prefix,"
                  f" {','.join(show(s) for s in free)} without")  # fmt: skip
        obs, _, terminated, truncated, info = env.step(action)
        d = base.data
        cap = d.xpos[task.cap]
        mid = d.site_xpos[sites].mean(0)
        force = info["fingertip_force"]
        threaded = task.threaded(d)
        if release is None and not threaded:
            release = t
        row = (
            t, threaded, task.turns(d), hand_yaw(env), base.ee_pos("right")[2],
            1000 * np.hypot(*(mid[:2] - cap[:2])), 1000 * (mid[2] - cap[2]),
            force[R_INDEX], force[R_MIDDLE], action[AA_INDEX], action[AA_MIDDLE],
        )  # fmt: skip
        rows.append(row)
        # where the left pads are on the bottle, and the bottle's yaw
        axis = np.hypot(*(d.site_xpos[left][:, :2] - d.xpos[task.bottle][:2]).T)
        brace.append(
            (*(1000 * axis), force[L_INDEX], force[L_MIDDLE], yaw_rad(d.xmat[task.bottle]))
        )
        if every and (t % every == 0 or terminated or truncated):
            print(
                f"{t:4d} {'threaded' if threaded else 'free    '} turns {row[2]:.2f} psi {row[3]:5.2f}"
                f" ee_z {row[4]:.4f} off {row[5]:5.1f} mm pad-cap z {row[6]:5.1f} mm"
                f" F index {row[7]:4.1f} middle {row[8]:4.1f} N  AA index {row[9]:+.2f}"
                f" middle {row[10]:+.2f}  progress {info.get('progress', 0.0):.2f}"
            )
        if release is not None and t == release:
            print(f"---- the thread runs out at step {t}")
        if terminated or truncated:
            success = bool(info["success"])
            failure = None if success else (info["failure"] or TIMEOUT)
            break
    env.close()
    r = np.array(rows, float)
    br = np.array(brace, float)
    late = br[min(BRACED_STEP, len(br) - 1) :]  # an episode that ended sooner: its last step
    brace_summary = {
        "wall_radius_mm": float(1000 * base.model.geom_size[task.wall, 0]),
        "pad_axis_mm": (float(np.median(late[:, 0])), float(np.median(late[:, 1]))),
        "loaded": float(np.mean((late[:, 2] > BRACE_N) & (late[:, 3] > BRACE_N))),
        "yaw_drift_deg": float(np.degrees(np.unwrap(br[:, 4])[-1] - br[0, 4])),
    }
    presses = []
    for a, b in segments(r[:, 7] + r[:, 8] > PRESS_N, GAP_STEPS):
        s = r[a : b + 1]
        presses.append({
            "steps": (a, b), "threaded": bool(s[0, 1]), "psi": (s[0, 3], s[-1, 3]),
            "ee_z": float(np.median(s[:, 4])), "index_n": float(np.median(s[:, 7])),
            "middle_n": float(np.median(s[:, 8])),
        })  # fmt: skip
    lifts = []
    for a, b in segments(r[:, 9] < SPREAD_RAD, GAP_STEPS):
        s = r[a : b + 1]
        lifts.append({
            "steps": (a, b), "lowest_pad_mm": float(s[:, 6].min()),
            "max_off_mm": float(s[:, 5].max()), "threaded": bool(s[0, 1]),
        })  # fmt: skip
    return {
        "release": release, "success": success, "failure": failure, "steps": len(rows),
        "progress": float(info.get("progress", 0.0)), "presses": presses, "lifts": lifts,
        "brace": brace_summary, "plans": plan_rows,
    }  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--policy", required=True, help="a load_policy spec: expert, a checkpoint")
    ap.add_argument("--seed", type=int, required=True, help="episode seed (eval seeds 1,000,000+)")
    ap.add_argument("--inference", nargs="*", metavar="NAME=VALUE", help="checkpoint overrides")
    ap.add_argument("--image-size", type=int, default=128, help="camera side, as evaluate")
    ap.add_argument("--every", type=int, default=5, help="print every N steps (0: summary only)")
    ap.add_argument("--plans", type=int, default=0, metavar="K",
                    help="HACo: at each replan after the release, where the lift begins in the "
                    "planned chunk and in K prefix-free samples")  # fmt: skip
    args = ap.parse_args()
    out = trace(
        args.policy, args.seed, inference_overrides(args.inference), args.image_size, args.every,
        args.plans,
    )  # fmt: skip
    outcome = "success" if out["success"] else out["failure"]
    print(f"\n{args.policy} seed {args.seed}: {outcome} after {out['steps']} steps, progress"
          f" {out['progress']:.2f}; thread out at step {out['release']}")  # fmt: skip
    print("presses (index + middle > 1 N):")
    for p in out["presses"]:
        a, b = p["steps"]
        print(
            f"  {a:4d}-{b:4d} ({b - a + 1:3d} steps) {'threaded' if p['threaded'] else 'free    '}"
            f" psi {p['psi'][0]:.2f}->{p['psi'][1]:.2f}  median ee_z {p['ee_z']:.4f}"
            f"  F index {p['index_n']:.1f} middle {p['middle_n']:.1f} N"
        )
    b = out["brace"]
    print(
        f"left brace (from step {BRACED_STEP}; bottle radius {b['wall_radius_mm']:.1f} mm):"
        f" index/middle pads {b['pad_axis_mm'][0]:.1f}/{b['pad_axis_mm'][1]:.1f} mm from the"
        f" axis (median), both above {BRACE_N} N {100 * b['loaded']:.0f} % of steps,"
        f" bottle yaw drift {b['yaw_drift_deg']:+.1f} deg"
    )
    print(f"lift attempts (index MCP_AA < {SPREAD_RAD}): {len(out['lifts'])}")
    for s in out["lifts"]:
        a, b = s["steps"]
        print(
            f"  {a:4d}-{b:4d} {'(thread held) ' if s['threaded'] else ''}lowest pad {s['lowest_pad_mm']:.1f} mm"
            f" above the cap origin, largest offset {s['max_off_mm']:.1f} mm"
        )


if __name__ == "__main__":
    main()
