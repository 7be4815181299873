"""HACo chunk-inference latency and training throughput for the default config (DESIGN §10).

``predict_chunk`` from an env-shaped observation (three 128² views, batch 1, every
``flow_steps`` Euler step, input conversion and de-normalisation included) against the
goal of ≤ 30 ms p50, and optimizer steps/s at a training batch size. The network is
freshly initialised with unit stats (the cost does not depend on the weights); pass
``--config`` overrides to size another variant.

    python benchmarks/policy_latency.py [--calls 60] [--rounds 3] [--batch-size 32] [--threads 2]
                                        [--config '{"d_model": 192}']
"""

from __future__ import annotations

import argparse
import json
import time

import haco_bench  # noqa: F401  (pins the CPU kernels before numpy loads)

# isort: split
import numpy as np
import torch

from haco_policy.haco import HacoConfig, HacoModel, HacoPolicy
from haco_policy.haco.normalize import STAT_NAMES

GOAL_MS = 30.0


def fake_obs(rng: np.random.Generator, size: int = 128) -> dict[str, np.ndarray]:
    """An observation with the env's keys and shapes (DESIGN §4)."""
    obs = {
        f"images/{c}": rng.integers(0, 256, (size, size, 3), dtype=np.uint8)
        for c in ("ego", "left_wrist", "right_wrist")
    }
    obs |= {
        "state": rng.standard_normal(130).astype(np.float32),
        "tactile/wrench": rng.standard_normal((10, 9, 6)).astype(np.float32),
        "tactile/deform": rng.random((10, 16, 16)).astype(np.float32),
        "torque": rng.standard_normal((9, 44)).astype(np.float32) * 0.1,
        "masks/tactile": np.ones(10, np.float32),
        "masks/torque": np.ones(44, np.float32),
    }
    return obs


def unit_stats() -> dict[str, np.ndarray]:
    sizes = {"state": 130, "action": 62, "intent": 44, "wrench": 6, "deform": 1, "torque": 44}
    out = {}
    for key in STAT_NAMES:
        name, stat = key.split(".")
        out[key] = (np.zeros if stat == "mean" else np.ones)(sizes[name], np.float32)
    return out


def chunk_latency(
    config: HacoConfig, calls: int, rounds: int = 1
) -> tuple[float, float, list[float]]:
    """p50 and p95 (ms) of ``predict_chunk`` over all calls, and the p50 of each round
    (rounds a few seconds apart show how much a shared machine's speed drifts)."""
    policy = HacoPolicy(HacoModel(config), unit_stats())
    rng = np.random.default_rng(0)
    obs = [fake_obs(rng) for _ in range(8)]
    for i in range(10):
        policy.predict_chunk(obs[i % 8])
    times, per_round = [], []
    for _ in range(rounds):
        mark = len(times)
        for i in range(calls):
            t0 = time.perf_counter()
            policy.predict_chunk(obs[i % 8])
            times.append(time.perf_counter() - t0)
        per_round.append(float(np.percentile(times[mark:], 50)) * 1e3)
    ms = np.array(times) * 1e3
    return float(np.percentile(ms, 50)), float(np.percentile(ms, 95)), per_round


def train_rate(config: HacoConfig, batch_size: int, steps: int) -> float:
    """Optimizer steps/s (forward, backward, clip, AdamW) on a fixed synthetic batch."""
    torch.manual_seed(0)
    model = HacoModel(config).train()
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4)
    g = torch.Generator().manual_seed(0)
    b, s = batch_size, config.image_size
    batch = {
        "state": torch.randn(b, 130),
        "wrench": torch.randn(b, 10, config.history, 6),
        "deform": torch.randn(b, 10, config.deform_size, config.deform_size),
        "torque": torch.randn(b, config.history, 44),
        "mask_tactile": torch.ones(b, 10),
        "mask_torque": torch.ones(b, 44),
        "instruction": torch.randint(0, config.vocab_buckets, (b, 32)),
        "target": torch.randn(b, config.horizon, config.y_dim),
        "valid": torch.ones(b, config.horizon, dtype=torch.bool),
    }
    if config.views:
        batch["images"] = torch.randint(0, 256, (b, len(config.views), s, s, 3), dtype=torch.uint8)

    def step() -> None:
        loss, _ = model(batch, g)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()

    for _ in range(3):
        step()
    t0 = time.perf_counter()
    for _ in range(steps):
        step()
    return steps / (time.perf_counter() - t0)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--calls", type=int, default=60, help="timed predict_chunk calls per round")
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--batch-size", type=int, default=32)
    p.add_argument("--train-steps", type=int, default=20, help="timed training steps")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--config", default="{}", help="HacoConfig overrides (JSON)")
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    config = HacoConfig.from_dict(json.loads(args.config))
    params = sum(t.numel() for t in HacoModel(config).parameters())
    print(
        f"config: d_model {config.d_model}, {config.n_layers} DiT blocks, {config.n_heads} heads, "
        f"H {config.horizon}, {config.flow_steps} Euler steps, views {list(config.views)} at "
        f"{config.image_size}² (from 128²), {params / 1e6:.2f} M parameters, {args.threads} threads"
    )
    p50, p95, rounds = chunk_latency(config, args.calls, args.rounds)
    verdict = "meets" if p50 <= GOAL_MS else "misses"
    print(
        f"predict_chunk: p50 {p50:.1f} ms, p95 {p95:.1f} ms over {args.rounds} × {args.calls} calls "
        f"({verdict} the {GOAL_MS:.0f} ms p50 goal); per-round p50 "
        + ", ".join(f"{r:.1f}" for r in rounds)
    )
    rate = train_rate(config, args.batch_size, args.train_steps)
    print(
        f"training: {rate:.2f} steps/s at batch {args.batch_size} "
        f"({rate * 7200:,.0f} steps, {rate * 7200 * args.batch_size / 1e6:.2f} M windows in 2 h)"
    )


if __name__ == "__main__":
    main()
