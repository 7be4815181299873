"""Is UnscrewCap's turn-to-lift decision visible in one observation? A linear probe.

For every press-and-turn sweep of a collected UnscrewCap dataset, the last 3 frames
before the sweep ends are labelled 1 if the lift follows (the operator's right-hand
targets change) and 0 if a regrasp follows. A logistic regression on the state, the
right fingertips' wrench history and the latest joint torques is fit on the first 70 %
of the episodes (L-BFGS, positives re-weighted, L2 1e-2) and tested on the rest. A test
AUC near 1 means one frame suffices; near 0.5, the decision needs memory or privileged
state.

    python tools/decision_probe.py DATASET [--episodes 100]

With ``--policy CHECKPOINT`` it asks a HACo policy instead: at the frames 1, 5, 10, 20 and
30 steps before each sweep's end it samples ``--draws`` chunks from the recorded
observation (no RTC prefix) and counts those that hold the lift (the scissor spread,
``trace_unscrew_cap.lift_step``), before the lift and before a regrasp. On a dataset the
policy was not trained on, that is how well it makes the decision on the expert's states.
"""

from __future__ import annotations

import argparse

import haco_bench  # noqa: F401  (pins the CPU kernels before numpy loads)

# isort: split
import numpy as np
import torch
from trace_unscrew_cap import lift_step  # tools/, beside this file

from haco_bench.data import codec, load_dataset, recorded_observation
from haco_bench.policies import load_policy
from haco_bench.spaces import ACTION_SLICES
from haco_policy.haco.windows import HAND_EPS

LEADS = (1, 5, 10, 20, 30)  # frames before a sweep's end at which --policy is asked

PRESS_Z = 1.05  # right EE target z (m) below which the nominal command presses the cap
RIGHT_Z = ACTION_SLICES["right_ee_pos"].start + 2  # the right EE's z target inside the action


def sweep_ends(nominal: np.ndarray) -> tuple[list[int], int]:
    """(the frames at which each press-and-turn sweep ends, the lift's first frame) of an
    episode's nominal actions (T, 62)."""
    hand = nominal[:, ACTION_SLICES["right_hand_q"]]
    change = np.flatnonzero(np.abs(np.diff(hand, axis=0)).max(1) > HAND_EPS)
    lift = int(change[change > 60][0]) + 1  # the first right-hand change after the start
    low = nominal[:lift, RIGHT_Z] < PRESS_Z
    low[:20] = False
    ends = [t for t in range(1, lift) if low[t - 1] and not low[t]]
    ends += [lift] if low[lift - 1] else []
    return ends, lift


def sweep_end_frames(root: str, episodes: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    ds = load_dataset(root)
    ds.features = {k: v for k, v in ds.features.items() if v["dtype"] not in codec.VISUAL_DTYPES}
    xs, ys, eps = [], [], []
    for k in range(min(episodes, ds.num_episodes)):
        ep = ds.episode(k)
        ends, lift = sweep_ends(ep["action.nominal"])
        for t in ends:
            for f in range(t - 3, t):
                xs.append(
                    np.concatenate([
                        ep["observation.state"][f],
                        ep["observation.tactile.wrench"][f, 5:10].ravel(),
                        ep["observation.torque"][f, -1],
                    ])
                )  # fmt: skip
                ys.append(float(t >= lift - 1))
                eps.append(k)
    return np.array(xs), np.array(ys), np.array(eps)


def policy_lift_rates(
    policy: str, root: str, episodes: int, draws: int, offsets=LEADS
) -> dict[int, tuple[float, int, float, int]]:
    """{d: (share of chunks holding the lift d frames before the lifting sweep's end, their
    number, the same before the other sweeps' ends, their number)} of ``policy``'s
    prefix-free chunks on the recorded observations of ``root``'s episodes."""
    torch.manual_seed(0)
    pol = load_policy(policy)
    pol.reset()
    ds = load_dataset(root)
    hits: dict[tuple[int, bool], list[bool]] = {(d, p): [] for d in offsets for p in (True, False)}
    for k in range(min(episodes, ds.num_episodes)):
        ep = ds.episode(k)
        ends, lift = sweep_ends(ep["action.nominal"])
        observed = recorded_observation(ep)
        for t in ends:
            for d in (d for d in offsets if t - d >= 0):
                obs = {key: v[t - d] for key, v in observed.items()}
                for _ in range(draws):
                    hits[(d, t >= lift - 1)].append(lift_step(pol.predict_chunk(obs)) is not None)
    return {
        d: (float(np.mean(hits[(d, True)] or [np.nan])), len(hits[(d, True)]),
            float(np.mean(hits[(d, False)] or [np.nan])), len(hits[(d, False)]))
        for d in offsets
    }  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dataset")
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--policy", metavar="CHECKPOINT", help="ask this HACo policy instead")
    ap.add_argument("--draws", type=int, default=2, help="with --policy: chunks per frame")
    args = ap.parse_args()
    if args.policy:
        torch.set_num_threads(1)
        rates = policy_lift_rates(args.policy, args.dataset, args.episodes, args.draws)
        print(f"{args.policy} on {args.dataset} ({args.episodes} episodes at most):")
        for d, (tp, n_tp, fp, n_fp) in rates.items():
            print(f"  {d:2d} frames before a sweep's end: the lift in {tp:.2f} of {n_tp} chunks"
                  f" before the lift, in {fp:.3f} of {n_fp} before a regrasp")  # fmt: skip
        return
    x, y, ep = sweep_end_frames(args.dataset, args.episodes)
    train = ep < int(0.7 * ep.max() + 1)
    mu, sd = x[train].mean(0), x[train].std(0) + 1e-6
    xt = torch.tensor((x - mu) / sd, dtype=torch.float32)
    yt = torch.tensor(y, dtype=torch.float32)
    w = torch.zeros(x.shape[1], requires_grad=True)
    b = torch.zeros(1, requires_grad=True)
    opt = torch.optim.LBFGS([w, b], max_iter=500)
    pos_weight = torch.tensor((1 - y[train]).sum() / y[train].sum())

    def closure():
        opt.zero_grad()
        logits = xt[train] @ w + b
        loss = torch.nn.functional.binary_cross_entropy_with_logits(
            logits, yt[train], pos_weight=pos_weight
        )
        loss = loss + 1e-2 * (w * w).sum()
        loss.backward()
        return loss

    opt.step(closure)
    with torch.no_grad():
        p = torch.sigmoid(xt @ w + b).numpy()
    print(f"{args.dataset}: {len(x)} frames, {int(y.sum())} before a lift, {len(set(ep))} episodes")
    for name, m in (("train", train), ("test", ~train)):
        pos, neg = p[m][y[m] == 1], p[m][y[m] == 0]
        auc = (pos[:, None] > neg[None, :]).mean()
        print(
            f"{name}: AUC {auc:.3f}  TPR {(pos > 0.5).mean():.2f}  FPR {(neg > 0.5).mean():.3f}"
            f"  ({len(pos)} positive, {len(neg)} negative frames)"
        )


if __name__ == "__main__":
    main()
