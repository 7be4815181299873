"""Which observation block keeps a policy from lifting UnscrewCap's loose cap? A swap probe.

The expert and POLICY each run the validation episode ``haco-bench evaluate --seed SEED
--episodes 1`` runs (its seeding order, cameras on at 128 px). At up to ``--frames`` of
the policy's own loose-cap presses late in a sweep (the thread run out, the right index
and middle pads pressing above 1 N, the hand's yaw past 1.5 rad of the sweep's 3; another
range with ``--yaw LO HI``), a second copy of the policy samples ``--draws`` chunks without an RTC prefix from the
policy's observation (``own``), from the expert's observation at its loose-cap press of
the nearest yaw (``expert``), and from the policy's observation with one block taken from
that expert frame: ``images``, ``state``, ``haptics`` (every tactile and torque key), and
each haptic key alone. A chunk holds the lift if its index MCP_AA command spreads
(``trace_unscrew_cap.lift_step``). A block whose swap raises the lift rate well above
``own`` carries what the policy's own presses lack. The mean pad forces of those frames
(policy against expert) are printed too. A seed the policy succeeds on is probed as well.

    python tools/swap_probe.py --policy runs/haco --seed 500009 500010
"""

from __future__ import annotations

import argparse
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import haco_bench  # noqa: E402, F401  (pins the CPU kernels before numpy loads)

# isort: split
import numpy as np  # noqa: E402
import torch  # noqa: E402
from trace_unscrew_cap import PRESS_N, R_INDEX, R_MIDDLE, lift_step  # noqa: E402  (tools/, beside this file)

from haco_bench.expert.plans.unscrew_cap import hand_yaw  # noqa: E402
from haco_bench.policies import start_episode  # noqa: E402
from haco_bench.registration import make_env  # noqa: E402
from haco_bench.sim import constants as C  # noqa: E402
from haco_policy import load_policy  # noqa: E402

LATE_RAD = (1.5, 4.0)  # yaw range of late in a sweep (a sweep turns the hand about 3 rad)
IMAGE_SIZE = 128  # evaluate's default camera size


def rollout(policy: str, seed: int) -> tuple[list[dict], bool]:
    """Each step's observation, whether the thread held after it, the right hand's yaw
    and its index + middle pad force; and whether the episode succeeded."""
    env = make_env("unscrew_cap", C.CAMERAS, IMAGE_SIZE, None)
    base = env.unwrapped
    steps: list[dict] = []
    try:
        obs, info, pol = start_episode(env, seed, policy)
        for _ in range(base.task.spec.max_episode_steps):
            action = pol.act(obs)
            frame = {"obs": {k: np.array(v) for k, v in obs.items()}}
            obs, _, terminated, truncated, info = env.step(action)
            f = info["fingertip_force"]
            frame.update(threaded=base.task.threaded(base.data), psi=hand_yaw(env),
                         press=float(f[R_INDEX] + f[R_MIDDLE]))  # fmt: skip
            steps.append(frame)
            if terminated or truncated:
                break
    finally:
        env.close()
    return steps, bool(info["success"])


def loose_presses(steps: list[dict], yaw: tuple[float, float] | None) -> list[int]:
    """The steps at which the right hand presses the loose cap (its yaw inside ``yaw``)."""
    lo, hi = yaw or (-np.inf, np.inf)
    return [
        i
        for i, s in enumerate(steps)
        if not s["threaded"] and s["press"] > PRESS_N and lo <= s["psi"] <= hi
    ]


def variants(own: dict, expert: dict) -> dict[str, dict]:
    """``own``, ``expert`` and ``own`` with each block (and each haptic key) swapped in."""
    images = [k for k in own if k.startswith("images/")]
    haptic = [k for k in own if k not in images and k != "state"]
    blocks = {"images": images, "state": ["state"], "haptics": haptic}
    blocks |= {k: [k] for k in haptic if not k.startswith("masks/")}
    out = {"own": own, "expert": expert}
    out |= {name: {**own, **{k: expert[k] for k in keys}} for name, keys in blocks.items()}
    return out


def pad_forces(obs: dict) -> np.ndarray:
    """(10,) each pad's latest force magnitude (N) from the tactile wrench history."""
    return np.linalg.norm(obs["tactile/wrench"][:, -1, :3], axis=1)


def probe(policy: str, seed: int, frames: int, draws: int, yaw=LATE_RAD) -> dict:
    expert_steps, _ = rollout("expert", seed)
    steps, ok = rollout(policy, seed)
    mine, theirs = loose_presses(steps, yaw), loose_presses(expert_steps, None)
    out = {"seed": seed, "success": ok, "steps": len(steps), "frames": len(mine)}
    if not mine or not theirs:
        return out
    psi = np.array([expert_steps[j]["psi"] for j in theirs])
    picked = mine[:: max(1, len(mine) // frames)][:frames]
    pol = load_policy(policy)  # a second copy: no committed prefix, no episode state
    torch.manual_seed(seed)
    lifts: dict[str, int] = {}
    own_f, exp_f = [], []
    for i in picked:
        j = theirs[int(np.argmin(np.abs(psi - steps[i]["psi"])))]
        own, expert = steps[i]["obs"], expert_steps[j]["obs"]
        own_f.append(pad_forces(own))
        exp_f.append(pad_forces(expert))
        for name, obs in variants(own, expert).items():
            hits = sum(lift_step(pol.predict_chunk(obs)) is not None for _ in range(draws))
            lifts[name] = lifts.get(name, 0) + hits
    n = draws * len(picked)
    out.update(draws=n, lift={k: v / n for k, v in lifts.items()},
               own_force=np.mean(own_f, 0), expert_force=np.mean(exp_f, 0))  # fmt: skip
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--policy", required=True, metavar="CHECKPOINT", help="a HACo checkpoint")
    ap.add_argument("--seed", type=int, nargs="+", required=True, help="validation seeds")
    ap.add_argument("--frames", type=int, default=12, help="loose-cap frames probed per seed")
    ap.add_argument("--draws", type=int, default=3, help="chunks sampled per frame and variant")
    ap.add_argument("--yaw", type=float, nargs=2, default=LATE_RAD, metavar=("LO", "HI"),
                    help="the right hand's yaw range (rad) of the probed frames")  # fmt: skip
    args = ap.parse_args()
    torch.set_num_threads(1)
    right = [R_INDEX, R_MIDDLE]
    for seed in args.seed:
        r = probe(args.policy, seed, args.frames, args.draws, tuple(args.yaw))
        head = f"seed {seed}: {'success' if r['success'] else 'failure'} after {r['steps']} steps"
        if "lift" not in r:
            print(f"{head}; no loose-cap presses to probe in that yaw range", flush=True)
            continue
        print(
            f"{head}; {r['frames']} loose-cap press frames at yaw {args.yaw[0]:g}-{args.yaw[1]:g} rad, {r['draws']} draws"
        )
        print("  lift rate: " + ", ".join(f"{k} {v:.2f}" for k, v in r["lift"].items()))
        print(f"  right index/middle pad N: policy {np.round(r['own_force'][right], 2)}, "
              f"expert {np.round(r['expert_force'][right], 2)}", flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
