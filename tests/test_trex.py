"""The T-Rex baseline (haco_policy.baselines.trex) on a tiny real dataset (2 episodes × 40
steps): overfit, checkpoint round trip, the slow-plan / fast-refine cadence, the cached plan,
masked tactile, the detached slow context, training and evaluation from the CLI."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from haco_bench.cli import main as cli_main
from haco_bench.policies import PolicyLoadError, load_policy
from haco_policy.baselines.trex import TrexConfig, TrexModel, TrexPolicy, load
from haco_policy.haco.checkpoint import save
from haco_policy.haco.windows import TrainingWindows
from haco_policy.registry import POLICY_TYPES
from haco_policy.train import resolve_config, train
from tests.frames import frame_obs

torch.set_num_threads(1)

TINY = dict(
    d_model=32, n_layers=2, n_heads=2, d_tactile=16, image_size=16, cnn_channels=[8, 16],
    horizon=16, execute_steps=4, later_offsets=4, vocab_buckets=64,
)  # fmt: skip


@pytest.fixture(scope="module")
def dataset(tiny_dataset):
    return tiny_dataset


@pytest.fixture(scope="module")
def run(dataset, tmp_path_factory):
    """A tiny T-Rex overfit on the two episodes: the checkpoint directory."""
    out = tmp_path_factory.mktemp("trex") / "run"
    return train(dataset, out, policy="trex", config=TINY, steps=200, batch_size=16, lr=3e-3,
                 seed=0, checkpoint_every=200, progress=False)  # fmt: skip


def windows_batch(dataset, config: TrexConfig, seed: int = 0) -> dict[str, torch.Tensor]:
    return TrainingWindows(dataset, config).sample(16, np.random.default_rng(seed))


def test_config_checks_and_registry():
    assert POLICY_TYPES["trex"].config_cls() is TrexConfig
    assert POLICY_TYPES["trex"].model_cls() is TrexModel
    cfg = TrexConfig()
    assert cfg.policy == "trex" and cfg.later_offsets == cfg.execute_steps == 10
    assert TrexConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ValueError, match=r"execute_steps \(12\) must be <= later_offsets \(10\)"):
        TrexConfig(execute_steps=12)
    with pytest.raises(ValueError, match=r"split_time must be in \(0, 1\), got 1.0"):
        TrexConfig(split_time=1.0)
    with pytest.raises(ValueError, match="fast_steps must be a positive integer"):
        TrexConfig(fast_steps=0)


def test_tiny_dataset_is_overfit(run, dataset):
    """Both losses fall well below their start, and refined chunks on training frames land
    near the recorded targets (closer than the targets' own spread)."""
    policy = load_policy(str(run))
    assert isinstance(policy, TrexPolicy)
    cfg = policy.config
    batch = windows_batch(dataset, cfg)
    torch.manual_seed(0)
    fresh = TrexModel(cfg).eval()
    start = fresh(batch, torch.Generator().manual_seed(1))[1]
    end = policy.model(batch, torch.Generator().manual_seed(1))[1]
    assert end["loss_slow"] < 0.3 * start["loss_slow"], (start, end)
    assert end["loss_fast"] < 0.3 * start["loss_fast"], (start, end)
    torch.manual_seed(0)
    policy.reset()
    ep = dataset.episode(1)[cfg.target_key]
    std = policy.norm.stats["action.std"]
    errs, spread = [], []
    for t in (0, 10, 20, 30):
        chunk = policy.predict_chunk(frame_obs(dataset, 40 + t))
        n = min(cfg.horizon, 40 - t)
        errs.append((((chunk[:n] - ep[t : t + n]) / std) ** 2).mean())
        spread.append((((ep[t : t + n] - ep.mean(0)) / std) ** 2).mean())
    assert np.mean(errs) < 0.35 * np.mean(spread), (errs, spread)


def test_checkpoint_round_trip_gives_identical_predictions(run, dataset, tmp_path):
    a = load_policy(str(run))
    copy = save(tmp_path / "copy", a.model, a.config, a.norm.stats, {"note": "resaved"})
    b = load_policy(str(copy))
    obs = frame_obs(dataset, 5)
    outs = []
    for policy in (a, b):
        torch.manual_seed(3)
        policy.reset()
        outs.append((policy.predict_chunk(obs), [policy.act(obs) for _ in range(6)]))
    assert outs[0][0].shape == (16, 62) and outs[0][0].dtype == np.float32
    assert all(x.shape == (62,) and x.dtype == np.float32 for x in outs[0][1])
    assert np.array_equal(outs[0][0], outs[1][0])
    assert all(np.array_equal(x, y) for x, y in zip(outs[0][1], outs[1][1], strict=True))
    torch.manual_seed(4)
    b.reset()
    assert not np.array_equal(b.predict_chunk(obs), outs[0][0])  # the seed picks the plan
    assert load(run, execute_steps=2).config.execute_steps == 2
    with pytest.raises(
        PolicyLoadError, match=r"execute_steps \(5\) must be <= later_offsets \(4\)"
    ):
        load(run, execute_steps=5)


def test_slow_expert_plans_once_per_chunk_and_fast_expert_runs_every_step(run, dataset):
    policy = load_policy(str(run))
    calls = {"plan": 0, "refine": 0}

    def counted(name):
        method = getattr(policy.model, name)

        def wrapper(*args, **kwargs):
            calls[name] += 1
            return method(*args, **kwargs)

        return wrapper

    policy.model.plan, policy.model.refine = counted("plan"), counted("refine")
    torch.manual_seed(0)
    policy.reset()
    n = 11
    actions = [policy.act(frame_obs(dataset, t)) for t in range(n)]
    assert calls == {"plan": math.ceil(n / policy.config.execute_steps), "refine": n}
    # a step's action is entry k (steps since the plan) of that step's refined chunk
    plan = policy.cached_plan
    chunk = policy.model.refine(plan, observation_batch(policy, frame_obs(dataset, n - 1)))[0]
    k = (n - 1) % policy.config.execute_steps
    expected = policy.norm.denormalize("action", chunk[k]).numpy()
    assert np.allclose(actions[-1], expected, atol=1e-6)


def observation_batch(policy, obs) -> dict[str, torch.Tensor]:
    from haco_policy.haco.inputs import observation_inputs

    return observation_inputs(obs, policy.config, policy.norm, policy.instruction, "cpu")


def test_tactile_changes_the_step_but_not_the_cached_plan(run, dataset):
    """Two rollouts with the same seed and observations but for the wrench at step 5 (the
    second step of the second chunk): every action but step 5's agrees and the plan is
    the same."""
    runs = []
    for bump in (0.0, 2.0):
        policy = load_policy(str(run))
        torch.manual_seed(0)
        policy.reset()
        actions, plans = [], []
        for t in range(7):
            obs = frame_obs(dataset, t)
            if t == 5:
                obs["tactile/wrench"] = (
                    obs["tactile/wrench"] + bump * policy.norm.stats["wrench.std"]
                )
            actions.append(policy.act(obs))
            plans.append(policy.cached_plan)
        runs.append((actions, plans))
    (a, plans_a), (b, plans_b) = runs
    assert all(np.array_equal(x, y) for i, (x, y) in enumerate(zip(a, b, strict=True)) if i != 5)
    assert not np.array_equal(a[5], b[5])  # without the wrench in its path: bit-equal
    assert plans_a[5] is plans_a[4] and plans_a[4] is not plans_a[3]  # one plan per chunk
    pa, pb = plans_a[5], plans_b[5]
    assert torch.equal(pa.x_split, pb.x_split)
    pairs = zip(pa.memory, pb.memory, strict=True)
    assert all(torch.equal(m[0], n[0]) and torch.equal(m[1], n[1]) for m, n in pairs)


def test_masked_tactile_is_ignored_and_stays_near_the_slow_finish(run, dataset):
    """With every pad masked the fast expert's chunk does not depend on the tactile values
    at all, and (trained with tactile dropout) it stays near the slow expert's own
    tactile-blind finish of the same plan."""
    policy = load_policy(str(run))
    model, std = policy.model, policy.norm.stats["action.std"]
    gaps, spread = [], []
    ep = dataset.episode(0)[policy.config.target_key]
    for t in (0, 12, 24):
        batch = observation_batch(policy, frame_obs(dataset, t))
        plan = model.plan(batch, torch.Generator().manual_seed(t))
        masked = {"mask_tactile": torch.zeros_like(batch["mask_tactile"])}
        a = model.refine(plan, {**masked, "wrench": batch["wrench"], "deform": batch["deform"]})
        noise = {k: torch.randn_like(batch[k]) * 3 for k in ("wrench", "deform")}
        assert torch.equal(a, model.refine(plan, {**masked, **noise}))
        full = model.refine(plan, batch)
        assert not torch.equal(a, full)
        slow = model.continue_slow(plan)
        to_raw = lambda y: policy.norm.denormalize("action", y[0]).numpy()  # noqa: E731
        gaps.append((((to_raw(a) - to_raw(slow)) / std) ** 2).mean())
        spread.append((((ep - ep.mean(0)) / std) ** 2).mean())
    assert np.mean(gaps) < 0.2 * np.mean(spread), (gaps, spread)


def test_fast_loss_leaves_the_slow_expert_untouched(dataset):
    """The fast expert reads a detached slow context: its loss sends no gradient to the
    vision, instruction, state encoders or the slow DiT, only to the tactile side."""
    cfg = resolve_config(TINY, dataset, "trex")
    torch.manual_seed(0)
    model = TrexModel(cfg)
    model.fast_loss(windows_batch(dataset, cfg), torch.Generator().manual_seed(0)).backward()
    slow_side = ("vision.", "instruction.", "state.", "slow.")
    for name, p in model.named_parameters():
        if name.startswith(slow_side):
            assert p.grad is None, name
    fast_grads = [
        p.grad for n, p in model.named_parameters() if n.startswith(("fast.", "tactile."))
    ]
    assert all(g is not None for g in fast_grads)
    assert sum(float(g.abs().sum()) for g in fast_grads) > 0
    model.zero_grad(set_to_none=True)
    loss, logs = model(windows_batch(dataset, cfg), torch.Generator().manual_seed(0))
    loss.backward()
    assert model.slow.blocks[0].ada.weight.grad is not None and set(logs) == {
        "loss",
        "loss_slow",
        "loss_fast",
    }


def test_cli_trains_and_evaluate_records_an_episode(dataset, tmp_path):
    from haco_bench.eval import evaluate

    out = tmp_path / "cli"
    args = ["train", "--dataset", str(dataset.root), "--out", str(out), "--policy", "trex",
            "--config", json.dumps(TINY), "--steps", "3", "--batch-size", "4", "--no-progress"]  # fmt: skip
    assert cli_main(args) == 0
    meta = json.loads((out / "config.json").read_text())
    assert meta["policy"] == "trex" and meta["extra"]["step"] == 3
    result = evaluate(str(out), "UnscrewCap-v0", episodes=1, max_steps=30, images=True,
                      image_size=32, workers=1, out=tmp_path / "r.json", progress=False)  # fmt: skip
    (row,) = result["tasks"]["HACo/UnscrewCap-v0"]["episodes"]
    assert row["error"] is None and row["steps"] > 0
    assert json.loads((tmp_path / "r.json").read_text())["policy"]["spec"] == str(out)
