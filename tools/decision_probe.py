"""Is UnscrewCap's turn-to-lift decision visible in one observation? A linear probe.

For every press-and-turn sweep of a collected UnscrewCap dataset, the last 3 frames
before the sweep ends are labelled 1 if the lift follows (the operator's right-hand
targets change) and 0 if a regrasp follows. A logistic regression on the state, the
right fingertips' wrench history and the latest joint torques is fit on the first 70 %
of the episodes (L-BFGS, positives re-weighted, L2 1e-2) and tested on the rest. A test
AUC near 1 means one frame suffices; near 0.5, the decision needs memory or privileged
state.

    python benchmarks/decision_probe.py DATASET [--episodes 100]
"""

from __future__ import annotations

import argparse

import haco_bench  # noqa: F401  (pins the CPU kernels before numpy loads)

# isort: split
import numpy as np
import torch

from haco_bench.data import codec, load_dataset
from haco_bench.spaces import ACTION_SLICES
from haco_policy.haco.windows import HAND_EPS

PRESS_Z = 1.05  # right EE target z (m) below which the nominal command presses the cap
RIGHT_Z = ACTION_SLICES["right_ee_pos"].start + 2  # the right EE's z target inside the action


def sweep_end_frames(root: str, episodes: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    ds = load_dataset(root)
    ds.features = {k: v for k, v in ds.features.items() if v["dtype"] not in codec.VISUAL_DTYPES}
    xs, ys, eps = [], [], []
    for k in range(min(episodes, ds.num_episodes)):
        ep = ds.episode(k)
        nominal = ep["action.nominal"]
        hand = nominal[:, ACTION_SLICES["right_hand_q"]]
        change = np.flatnonzero(np.abs(np.diff(hand, axis=0)).max(1) > HAND_EPS)
        lift = int(change[change > 60][0]) + 1  # the first right-hand change after the start
        low = nominal[:lift, RIGHT_Z] < PRESS_Z
        low[:20] = False
        ends = [t for t in range(1, lift) if low[t - 1] and not low[t]]
        ends += [lift] if low[lift - 1] else []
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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dataset")
    ap.add_argument("--episodes", type=int, default=100)
    args = ap.parse_args()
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
