"""HACo training, checkpoints and the policy, on a tiny real dataset (2 episodes × 40 steps)."""

from __future__ import annotations

import hashlib
import json
import shutil

import numpy as np
import pytest
import torch
from safetensors.torch import load_file, save_file

from haco_bench.cli import main as cli_main
from haco_bench.collect import collect
from haco_bench.data import load_dataset
from haco_policy import PolicyLoadError, load_policy
from haco_policy.haco import HacoPolicy, load, read_config
from haco_policy.haco.windows import TrainingWindows, decision_windows
from haco_policy.train import TrainError, train
from tests.frames import frame_obs

torch.set_num_threads(1)

TINY = dict(
    d_model=32, n_layers=2, n_heads=2, d_haptic=16, haptic_layers=1, image_size=16,
    cnn_channels=[8, 16], horizon=16, rtc_max_prefix=6, rtc_prefix=4, execute_steps=8,
    flow_steps=3, vocab_buckets=64,
)  # fmt: skip


@pytest.fixture(scope="module")
def dataset(tiny_dataset):
    return tiny_dataset


@pytest.fixture(scope="module")
def run(dataset, tmp_path_factory):
    """A tiny HACo overfit on the two episodes (EMA on): the checkpoint directory."""
    out = tmp_path_factory.mktemp("haco") / "run"
    return train(dataset, out, config=TINY, steps=300, batch_size=32, lr=3e-3, seed=0,
                 ema=0.99, checkpoint_every=150, progress=False)  # fmt: skip


def seeded_chunk(policy, obs, seed: int = 0) -> np.ndarray:
    """``policy.predict_chunk(obs)`` with the policy's noise generator seeded from ``seed``."""
    torch.manual_seed(seed)
    policy.reset()
    return policy.predict_chunk(obs)


def test_tiny_dataset_is_overfit(run, dataset):
    """Training drives the flow loss well below its start, and sampled chunks land near the
    recorded actions (closer than the spread of the actions themselves)."""
    meta = json.loads((run / "config.json").read_text())
    assert meta["policy"] == "haco" and meta["format"] == 1 and meta["extra"]["step"] == 300
    assert meta["extra"]["loss"] < 0.45  # starts near 2.7
    policy = load(run)
    torch.manual_seed(0)
    policy.reset()
    ep = dataset.episode(1)
    errs, spread = [], []
    for t in (0, 10, 20, 30):
        chunk = policy.predict_chunk(frame_obs(dataset, 40 + t))
        n = min(16, 40 - t)
        std = policy.norm.stats["action.std"]
        errs.append((((chunk[:n] - ep["action"][t : t + n]) / std) ** 2).mean())
        spread.append((((ep["action"][t : t + n] - ep["action"].mean(0)) / std) ** 2).mean())
    # about 0.25 of the spread with the straight-down brace's demonstrations
    assert np.mean(errs) < 0.35 * np.mean(spread), (errs, spread)


def test_checkpoint_round_trip_gives_identical_predictions(run, dataset, tmp_path):
    from haco_policy.haco import save

    a = load(run)
    copy = save(tmp_path / "copy", a.model, a.config, a.norm.stats, {"note": "resaved"})
    b = load(copy)
    obs = frame_obs(dataset, 5)
    outs = []
    for policy in (a, b):
        torch.manual_seed(3)
        policy.reset()
        outs.append((policy.predict_chunk(obs), [policy.act(obs) for _ in range(12)]))
    assert np.array_equal(outs[0][0], outs[1][0])
    assert all(np.array_equal(x, y) for x, y in zip(outs[0][1], outs[1][1], strict=True))
    assert outs[0][0].shape == (16, 62) and outs[0][0].dtype == np.float32


def test_act_joins_chunks_through_the_committed_prefix(run, dataset):
    """act() executes 8 steps of a chunk, then replans with the next 4 as the new chunk's
    prefix: those 4 executed actions are exactly the old chunk's plan."""
    policy = load(run)
    torch.manual_seed(0)
    policy.reset()
    obs = frame_obs(dataset, 0)
    first = policy._chunk(obs, None)[1]
    torch.manual_seed(0)
    policy.reset()
    assert policy.last_plan is None
    actions, plans = [], []
    for t in range(16):
        actions.append(policy.act(frame_obs(dataset, t)))
        plans.append(policy.last_plan)
    assert all(a.shape == (62,) and a.dtype == np.float32 for a in actions)
    assert np.array_equal(plans[0], first) and all(p is plans[0] for p in plans[:8])
    assert plans[8] is not plans[0] and np.array_equal(plans[8][:4], first[8:12])  # replanned
    assert np.array_equal(np.stack(actions[:8]), first[:8])
    assert np.array_equal(np.stack(actions[8:12]), first[8:12])  # the committed prefix
    assert not np.array_equal(np.stack(actions[12:16]), first[12:16])  # replanned
    # predict_chunk with an explicit prefix reproduces it bit for bit
    prefix = first[3:7] + 0.01
    assert np.array_equal(policy.predict_chunk(obs, prefix=prefix)[:4], prefix)
    # same seed before reset, same actions
    torch.manual_seed(0)
    policy.reset()
    assert all(np.array_equal(policy.act(frame_obs(dataset, t)), actions[t]) for t in range(16))


def test_images_are_required_only_when_trained_with(run, dataset, tmp_path):
    """A camera policy names the missing views; a dataset without images trains a policy
    (cameras taken from the dataset: none) that acts on image-free observations."""
    obs = frame_obs(dataset, 0)
    blind_obs = {k: v for k, v in obs.items() if not k.startswith("images/")}
    with pytest.raises(
        ValueError, match=r"lacks \['images/ego', 'images/left_wrist', 'images/right_wrist'\]"
    ):
        load(run).act(blind_obs)
    root = tmp_path / "blind_data"
    collect(
        "UnscrewCap-v0", 1, root, images=False, max_steps=12, keep_failures=True, progress=False
    )
    with pytest.raises(
        TrainError, match=r"lacks \['observation.images.ego'\] that the config needs"
    ):
        train(root, tmp_path / "x", config={**TINY, "cameras": ["ego"]}, steps=1, progress=False)
    out = train(root, tmp_path / "blind", config=TINY, steps=2, batch_size=4, progress=False)
    policy = load(out)
    assert policy.config.views == () and policy.model.vision is None
    assert policy.act(blind_obs).shape == (62,) and policy.act(obs).shape == (62,)


@pytest.fixture
def ckpt(run, tmp_path):
    dst = tmp_path / "ckpt"
    shutil.copytree(run, dst)
    return dst


def _rewrite_weights(ckpt, tensors):
    save_file(tensors, ckpt / "model.safetensors")
    meta = json.loads((ckpt / "config.json").read_text())
    meta["weights_sha256"] = hashlib.sha256((ckpt / "model.safetensors").read_bytes()).hexdigest()
    (ckpt / "config.json").write_text(json.dumps(meta))


def test_load_errors(ckpt):
    assert isinstance(load(ckpt), HacoPolicy)
    weights = load_file(ckpt / "model.safetensors")
    (ckpt / "model.safetensors").unlink()
    with pytest.raises(PolicyLoadError, match=r"lacks model\.safetensors$"):
        load(ckpt)
    _rewrite_weights(ckpt, {k: v for k, v in weights.items() if not k.startswith("stats.intent")})
    with pytest.raises(
        PolicyLoadError, match=r"lacks normalisation stats \['intent.mean', 'intent.std'\]"
    ):
        load(ckpt)
    bad = dict(weights)
    bad["model.expert.out.weight"] = torch.zeros(3, 3)
    _rewrite_weights(ckpt, bad)
    with pytest.raises(
        PolicyLoadError,
        match=r"expert\.out\.weight has shape \[3, 3\], the config makes \[106, 32\]",
    ):
        load(ckpt)
    _rewrite_weights(ckpt, weights)
    meta = json.loads((ckpt / "config.json").read_text())
    meta["config"]["no_cis"] = True  # a config the weights were not trained with
    (ckpt / "config.json").write_text(json.dumps(meta))
    with pytest.raises(PolicyLoadError, match="does not fit config.json"):
        load(ckpt)
    meta["config"]["no_cis"], meta["weights_sha256"] = False, "0" * 64
    (ckpt / "config.json").write_text(json.dumps(meta))
    with pytest.raises(PolicyLoadError, match="does not match config.json"):
        load(ckpt)
    meta["config"]["d_modle"] = 3
    (ckpt / "config.json").write_text(json.dumps(meta))
    with pytest.raises(
        PolicyLoadError, match=r"bad HACo config: unknown HacoConfig keys \['d_modle'\]"
    ):
        read_config(ckpt)
    (ckpt / "config.json").unlink()
    with pytest.raises(PolicyLoadError, match=r"lacks config\.json$"):
        load(ckpt)
    with pytest.raises(PolicyLoadError, match="is not a directory"):
        load(ckpt / "nope")


def test_load_overrides_inference_settings(run):
    policy = load(run, execute_steps=4, flow_steps=2, rtc_prefix=0, noise_scale=0.5)
    assert (policy.config.execute_steps, policy.model.config.flow_steps) == (4, 2)
    assert policy.model.config.noise_scale == 0.5
    with pytest.raises(PolicyLoadError, match=r"can override only .* got \['d_model'\]"):
        load(run, d_model=8)
    with pytest.raises(PolicyLoadError, match="bad inference settings"):
        load(run, rtc_prefix=99)
    with pytest.raises(PolicyLoadError, match="noise_scale must be a number"):
        load(run, noise_scale=float("nan"))
    assert load_policy(str(run), inference={"noise_scale": 0.25}).model.config.noise_scale == 0.25


def test_resume_continues_from_the_saved_step(dataset, tmp_path):
    """4 steps straight, or 2 steps then resume to 4: the same weights, bit for bit."""
    kw = dict(config=TINY, batch_size=4, lr=1e-3, seed=1, ema=0.9, progress=False)
    straight = train(dataset, tmp_path / "a", steps=4, checkpoint_every=2, **kw)
    split = train(dataset, tmp_path / "b", steps=2, checkpoint_every=2, **kw)
    state = torch.load(split / "train_state.pt", weights_only=True)
    assert state["step"] == 2
    with pytest.raises(TrainError, match="already holds a training run: pass resume=True"):
        train(dataset, split, steps=4, **kw)
    train(dataset, split, steps=4, checkpoint_every=2, resume=True, **kw)
    a = torch.load(straight / "train_state.pt", weights_only=True)
    b = torch.load(split / "train_state.pt", weights_only=True)
    assert a["step"] == b["step"] == 4
    assert all(torch.equal(a["model"][k], b["model"][k]) for k in a["model"])
    assert all(torch.equal(a["ema"][k], b["ema"][k]) for k in a["ema"])
    assert json.loads((split / "config.json").read_text())["extra"]["step"] == 4
    with pytest.raises(TrainError, match="config differs"):
        train(dataset, split, steps=6, resume=True, **{**kw, "config": {**TINY, "d_model": 64}})


def test_train_argument_errors_and_cli(dataset, tmp_path, capsys):
    if not torch.cuda.is_available():
        with pytest.raises(TrainError, match="CUDA is not available"):
            train(dataset, tmp_path / "x", config=TINY, steps=1, device="cuda", progress=False)
    with pytest.raises(TrainError, match=r"bad HACo config: unknown HacoConfig keys \['widht'\]"):
        train(dataset, tmp_path / "x", config={"widht": 1}, steps=1, progress=False)
    args = ["train", "--dataset", str(dataset.root), "--out", str(tmp_path / "cli"), "--policy", "haco",
            "--config", json.dumps(TINY), "--steps", "2", "--batch-size", "4", "--no-progress"]  # fmt: skip
    assert cli_main(args) == 0
    assert load(tmp_path / "cli").config.d_model == 32
    assert cli_main(args) == 2 and "already holds a training run" in capsys.readouterr().err


def test_haco_bench_evaluate_runs_a_checkpoint(run, tmp_path):
    """The checkpoint directory as an evaluate spec: cameras on, the same rows in-process
    and in two fresh worker processes (torch's global RNG is seeded per episode, and an
    in-process episode runs on one thread, as the workers do, whatever the caller set)."""
    from haco_bench.eval import EvalError, evaluate

    kw = dict(episodes=2, max_steps=10, images=True, image_size=32, progress=False)
    torch.set_num_threads(2)
    try:
        a = evaluate(str(run), "UnscrewCap-v0", out=tmp_path / "a.json", **kw)
        assert torch.get_num_threads() == 1
    finally:
        torch.set_num_threads(1)
    b = evaluate(str(run), "UnscrewCap-v0", out=tmp_path / "b.json", workers=2, **kw)
    rows = lambda r: [
        {k: v for k, v in e.items() if k != "wall_s"}
        for e in r["tasks"]["HACo/UnscrewCap-v0"]["episodes"]
    ]  # noqa: E731
    assert [e["error"] for e in rows(a)] == [None, None] and rows(a) == rows(b)
    assert a["settings"]["images"] is True and a["policy"]["checksum"].startswith("sha256:")
    assert "inference" not in a["settings"]
    c = evaluate(
        str(run), "UnscrewCap-v0", out=tmp_path / "c.json", inference={"noise_scale": 0}, **kw
    )
    assert c["settings"]["inference"] == {"noise_scale": 0} and rows(c)[0]["error"] is None
    with pytest.raises(EvalError, match=r"can override only .* got \['d_model'\]"):
        evaluate(str(run), "UnscrewCap-v0", out=tmp_path / "d.json", inference={"d_model": 8}, **kw)


def test_decision_windows_mark_chunks_holding_a_hand_change():
    # two episodes of 5 frames; the hand targets change between frames 2-3 and 7-8
    change = np.zeros(10, bool)
    change[[2, 7]] = True
    end = np.repeat([5, 10], 5)
    got = decision_windows(change, end, horizon=3)
    # window t holds frames t..t+2 of its episode: a change at s needs s and s+1 in it
    assert got.tolist() == [False, True, True, False, False, False, True, True, False, False]
    assert decision_windows(change, end, horizon=1).sum() == 0


def test_decision_weight_oversamples_decision_windows(dataset):
    from haco_policy.haco.config import HacoConfig

    cfg = HacoConfig.from_dict(
        {
            **TINY,
            "cameras": [],
            "horizon": 4,
            "rtc_max_prefix": 2,
            "rtc_prefix": 2,
            "execute_steps": 2,
        }
    )
    plain = TrainingWindows(dataset, cfg)
    weighted = TrainingWindows(dataset, cfg, decision_weight=4.0)
    share = weighted.decision.mean()
    assert 0.0 < share < 1.0 and plain.decision.sum() == 0  # plain runs do not look
    want = 4 * share / (4 * share + 1 - share)
    assert weighted.decision_share == pytest.approx(want)
    rng = np.random.default_rng(0)
    frames = np.concatenate(
        [np.searchsorted(weighted._cdf, rng.random(1000), side="right") for _ in range(4)]
    )
    assert weighted.decision[frames].mean() == pytest.approx(want, abs=0.03)
    with pytest.raises(ValueError, match="decision_weight must be >= 1"):
        TrainingWindows(dataset, cfg, decision_weight=0.5)


def test_init_starts_from_the_checkpoint_weights(run, dataset, tmp_path):
    """lr 0: a run initialised from a checkpoint saves that checkpoint's weights unchanged."""
    out = train(dataset, tmp_path / "ft", init=run, steps=2, lr=0.0, batch_size=4,
                decision_weight=3.0, progress=False)  # fmt: skip
    a, b = load(run), load(out)
    assert a.config == b.config
    sa, sb = a.model.state_dict(), b.model.state_dict()
    assert all(torch.equal(sa[k], sb[k]) for k in sa)
    extra = json.loads((out / "config.json").read_text())["extra"]["train"]
    assert extra["init"] == str(run) and extra["decision_weight"] == 3.0
    with pytest.raises(TrainError, match="takes the checkpoint's config"):
        train(dataset, tmp_path / "ft2", init=run, config=TINY, steps=1, progress=False)
    with pytest.raises(TrainError, match="init: checkpoint .* is not a directory"):
        train(dataset, tmp_path / "ft3", init=tmp_path / "nope", steps=1, progress=False)
    with pytest.raises(TrainError, match="resume: .* decision_weight 3.0, not 1.0"):
        train(dataset, out, steps=3, resume=True, progress=False)


def test_offset_moments_match_a_direct_count():
    from haco_policy.haco.windows import offset_moments

    rng = np.random.default_rng(0)
    target, ref = rng.normal(size=(7, 2)), rng.normal(size=(7, 2))
    end = np.array([3, 3, 3, 7, 7, 7, 7])
    diffs = [target[t + k] - ref[t] for t in range(7) for k in range(4) if t + k < end[t]]
    mean, std = offset_moments(target, ref, end, horizon=4)
    np.testing.assert_allclose(mean, np.mean(diffs, 0), atol=1e-12)
    np.testing.assert_allclose(std, np.std(diffs, 0), atol=1e-12)


def test_ee_position_indices_of_the_state():
    """EE_POS_STATE picks the EE sites' world positions out of the state, the frame the
    action's ARM_POS targets are given in."""
    import gymnasium as gym

    from haco_bench.spaces import ARM_POS, EE_POS_STATE

    env = gym.make("HACo/UnscrewCap-v0", cameras=())
    obs, _ = env.reset(seed=0)
    base = env.unwrapped
    np.testing.assert_allclose(
        obs["state"][EE_POS_STATE], np.r_[base.ee_pos("left"), base.ee_pos("right")], atol=1e-6
    )
    from haco_bench.expert.motions import hold_action

    np.testing.assert_allclose(hold_action(env)[ARM_POS], obs["state"][EE_POS_STATE], atol=1e-6)
    env.close()


def test_relative_arm_targets_and_policy(dataset, tmp_path):
    """relative_arm: a window's arm targets are offsets from the EE position observed at its
    start (z-scored with the offsets' own stats), every other channel is as in the absolute
    representation; the trained policy adds the observed positions back, fits the recorded
    actions and reproduces a committed prefix exactly."""
    from haco_bench.spaces import ARM_POS, EE_POS_STATE
    from haco_policy.haco.config import HacoConfig
    from haco_policy.haco.inputs import observation_inputs
    from haco_policy.haco.normalize import Normalizer
    from haco_policy.train import resolve_config

    cfg = resolve_config(TINY, dataset)
    rel_cfg = HacoConfig.from_dict({"relative_arm": True}, base=cfg)
    absolute, relative = TrainingWindows(dataset, cfg), TrainingWindows(dataset, rel_cfg)
    frames = np.array([0, 5, 30, 45])
    a, r = absolute.batch(frames), relative.batch(frames)
    other = np.setdiff1d(np.arange(absolute.target.shape[1]), ARM_POS)
    torch.testing.assert_close(a["target"][..., other], r["target"][..., other])
    assert not torch.allclose(a["target"][..., ARM_POS], r["target"][..., ARM_POS])
    norm = Normalizer(relative.stats)
    actions = np.concatenate([dataset.episode(k)["action"] for k in range(2)])
    states = np.concatenate([dataset.episode(k)["observation.state"] for k in range(2)])
    got = norm.denormalize("action", r["target"][..., :62].numpy())[..., ARM_POS]
    for i, t in enumerate(frames):
        n = min(16, relative.end[t] - t)
        want = actions[t : t + n, ARM_POS] - states[t, EE_POS_STATE]
        np.testing.assert_allclose(got[i, :n], want, atol=1e-5)

    run = train(dataset, tmp_path / "rel", config={**TINY, "relative_arm": True}, steps=300,
                batch_size=32, lr=3e-3, seed=0, ema=0.99, progress=False)  # fmt: skip
    policy = load(run)
    assert policy.config.relative_arm
    # the chunk is the network's sample with the observed EE positions added back
    obs = frame_obs(dataset, 50)
    chunk = seeded_chunk(policy, obs)
    torch.manual_seed(0)
    policy.reset()
    batch = observation_inputs(obs, policy.config, policy.norm, policy.instruction, "cpu")
    with torch.inference_mode():
        y = policy.model.sample(batch, policy._generator, None)[0]
    offsets = policy.norm.denormalize("action", y[:, :62]).numpy()[:, ARM_POS]
    np.testing.assert_allclose(chunk[:, ARM_POS] - obs["state"][EE_POS_STATE], offsets, atol=1e-6)
    # and it fits: closer to the recorded arm targets than holding the observed pose is
    errs, hold = [], []
    for t in (20, 50, 60):
        chunk = policy.predict_chunk(frame_obs(dataset, t))
        errs.append(np.abs(chunk[:8, ARM_POS] - actions[t : t + 8, ARM_POS]).mean())
        hold.append(np.abs(actions[t : t + 8, ARM_POS] - states[t, EE_POS_STATE]).mean())
    assert np.mean(errs) < 0.5 * np.mean(hold), (errs, hold)
    # committed prefixes are reproduced exactly, given or carried across a replan
    obs = frame_obs(dataset, 3)
    prefix = actions[3:7] + 0.002
    assert np.array_equal(policy.predict_chunk(obs, prefix=prefix)[:4], prefix)
    torch.manual_seed(0)
    policy.reset()
    first = policy._chunk(frame_obs(dataset, 0), None)[1]
    torch.manual_seed(0)
    policy.reset()
    acts = [policy.act(frame_obs(dataset, t)) for t in range(12)]
    assert np.array_equal(np.stack(acts[:12]), first[:12])  # 8 executed + 4 committed


def test_several_datasets_train_as_one(dataset, tmp_path):
    import copy

    from haco_bench.data import CorruptDataset, DatasetUnion
    from haco_policy.haco.config import HacoConfig

    other = tmp_path / "copy"
    shutil.copytree(dataset.root, other)
    union = DatasetUnion([dataset, load_dataset(other)])
    assert (len(union), union.num_episodes) == (2 * len(dataset), 2 * dataset.num_episodes)
    np.testing.assert_array_equal(union.episode(2)["action"], dataset.episode(0)["action"])
    with pytest.raises(IndexError, match="out of range"):
        union.episode(4)
    cfg = HacoConfig.from_dict({**TINY, "cameras": []})
    one, two = TrainingWindows(dataset, cfg), TrainingWindows(union, cfg)
    assert two.frames == 2 * one.frames
    np.testing.assert_allclose(two.target[one.frames :], one.target, atol=1e-5)
    out = train([dataset.root, other], tmp_path / "run", config=TINY, steps=2, batch_size=4,
                progress=False)  # fmt: skip
    run = read_config(out)[1]["extra"]["train"]
    assert run["dataset"] == [str(dataset.root), str(other)] and run["frames"] == len(union)
    with pytest.raises(TrainError, match="lists a directory twice"):
        train([dataset.root, dataset.root], tmp_path / "x", config=TINY, steps=1, progress=False)
    odd = copy.copy(load_dataset(other))
    odd.features = {**odd.features, "observation.state": {"dtype": "float32", "shape": [131]}}
    with pytest.raises(CorruptDataset, match="disagree on 'observation.state'"):
        DatasetUnion([dataset, odd])


def test_collect_takeover_records_the_expert_after_a_checkpoint_drove(run, tmp_path, capsys):
    from haco_bench.cli import main as cli

    root = tmp_path / "takeover"
    collect("UnscrewCap-v0", 1, root, images=True, image_size=32, max_steps=40,
            keep_failures=True, progress=False, takeover=str(run))  # fmt: skip
    state = json.loads((root / "meta" / "collect_state.json").read_text())
    assert state["config"]["takeover"]["policy"] == str(run)
    assert state["config"]["takeover"]["weights_sha256"] == read_config(run)[1]["weights_sha256"]
    attempt = state["attempts"][0]
    assert attempt["takeover_step"] == 40  # the tiny policy never lets the thread out
    ds = load_dataset(root)
    assert ds.num_episodes == 1 and len(ds) == attempt["steps"] > 0
    # the recorded actions are the expert's: its first command is the takeover plan's rise
    first = ds.episode(0)["action.nominal"][0]
    assert np.all(np.isfinite(first))
    base = ["collect", "--task", "UnscrewCap-v0", "--episodes", "1", "--out", str(root),
            "--image-size", "32", "--max-steps", "40", "--keep-failures", "--no-progress"]  # fmt: skip
    assert cli([*base, "--takeover", str(tmp_path)]) == 2
    assert "--takeover" in capsys.readouterr().err
    assert cli(base) == 2  # resuming without the takeover is another collection
    assert "was collected with takeover=" in capsys.readouterr().err


def test_memory_features_look_back_by_stride_within_the_episode():
    from haco_policy.haco.config import HacoConfig
    from haco_policy.haco.inputs import memory_features

    cfg = HacoConfig(memory_steps=2, memory_stride=3)
    ee = np.arange(10, dtype=np.float32)[:, None] * np.ones(6, np.float32)  # frame i: all i
    index, start = np.array([9, 4, 1]), np.array([5, 0, 0])
    mem = memory_features(ee, index, start, cfg).reshape(3, 2, 6)
    np.testing.assert_array_equal(mem[..., 0], [[-3, -4], [-3, -4], [-1, -1]])
    with pytest.raises(ValueError, match="memory_steps must be an int >= 0"):
        HacoConfig(memory_steps=-1)


def test_memory_fine_tune_starts_as_its_checkpoint_and_sees_what_training_saw(
    run, dataset, tmp_path
):
    """init= with a memory added: zero-initialised, so the fine-tune starts as the checkpoint;
    the policy's step history gives the training windows' memory features."""
    from haco_policy.haco.inputs import memory_features

    mem = {"memory_steps": 3, "memory_stride": 4}
    out = train(dataset, tmp_path / "mem", init=run, config=mem, steps=2, lr=0.0, batch_size=4,
                progress=False)  # fmt: skip
    a, b = load(run), load(out)
    assert (b.config.memory_steps, b.config.memory_stride) == (3, 4)
    assert not b.model.state_dict()["memory.weight"].any()
    obs = frame_obs(dataset, 10)
    np.testing.assert_array_equal(seeded_chunk(b, obs), seeded_chunk(a, obs))
    windows = TrainingWindows(dataset, b.config)
    b.reset()
    for i in range(12):  # episode 0, frames 0 .. 11, as a rollout would see them
        b.act(frame_obs(dataset, i))
    ee = np.stack(b._history)
    got = memory_features(ee, np.array([len(ee) - 1]), np.zeros(1, np.int64), b.config)[0]
    np.testing.assert_allclose(got, windows.inputs["memory"][11], atol=1e-5)
    assert np.abs(got).max() > 0  # the hand moved in those steps
    with pytest.raises(TrainError, match="has a memory already"):
        train(dataset, tmp_path / "mem2", init=out, config=mem, steps=1, progress=False)
    with pytest.raises(TrainError, match="may only add"):
        train(dataset, tmp_path / "mem3", init=run, config={"d_model": 64}, steps=1, progress=False)


def test_contact_memory_compares_a_press_with_the_earlier_ones():
    """Per hand: segments of summed pad force > CONTACT_N, dips of GAP_STEPS bridged,
    grazes shorter than MIN_STEPS forgotten; the current segment's running mean height
    against the highest earlier segment and the one just before (SCALE_M units), and the
    pads' mean forces over the current and the previous segment (FORCE_N units)."""
    from haco_bench.spaces import EE_POS_STATE
    from haco_policy.haco.contact import (
        CONTACT_N,
        FORCE_N,
        HAND_DIM,
        SCALE_M,
        ContactMemory,
        contact_features,
    )

    def obs(z_right, force_right, z_left=0.9):
        state = np.zeros(130, np.float32)
        state[EE_POS_STATE[2]], state[EE_POS_STATE[5]] = z_left, z_right
        wrench = np.zeros((10, 9, 6), np.float32)
        wrench[6, -1, 2] = force_right  # the right index pad; the newest sample is last
        wrench[6, :-1, 2] = 100.0  # older samples are not read
        return state, wrench

    on, off = CONTACT_N + 1.0, 0.0
    steps = (
        [obs(1.000, on)] * 4 + [obs(1.0, off)] * 2 + [obs(1.000, on)] * 4  # A: one segment
        + [obs(1.05, off)] * 10
        + [obs(1.100, on)] * 2  # a graze: not remembered
        + [obs(1.05, off)] * 10
        + [obs(0.998, 2 * on)] * 6  # B: 2 mm lower than A, twice the force
        + [obs(1.05, off)] * 10
        + [obs(0.996, on)] * 2  # C, so far: 4 mm below A, 2 mm below B
    )  # fmt: skip
    feats = contact_features(np.stack([s for s, _ in steps]), np.stack([w for _, w in steps]))
    assert feats.shape == (len(steps), 2 * HAND_DIM) and feats.dtype == np.float32
    right = feats[:, HAND_DIM:]
    assert not feats[:, :HAND_DIM].any()  # the left hand never touched
    index_now, index_before = 3 + 1, 3 + 5 + 1  # right index pad: current, previous segment
    f = on / FORCE_N
    assert not right[:10, :3].any() and not right[:10, index_before].any()  # A: nothing earlier
    np.testing.assert_allclose(right[:10, index_now], f, rtol=1e-6)
    np.testing.assert_allclose(
        right[21, [0, 1, 2, index_before]], [-4.0, -4.0, 1.0, f]
    )  # graze, clipped
    b = right[32 + 5]
    np.testing.assert_allclose(b[:3], [0.002 / SCALE_M, 0.002 / SCALE_M, 1.0], atol=1e-4)
    np.testing.assert_allclose(b[[index_now, index_before]], [2 * f, f], rtol=1e-6)  # A before B
    np.testing.assert_allclose(right[40], b)  # held between contacts
    c = right[-1]
    np.testing.assert_allclose(c[:3], [0.004 / SCALE_M, 0.002 / SCALE_M, 1.0], atol=1e-4)
    np.testing.assert_allclose(c[[index_now, index_before]], [f, 2 * f], rtol=1e-6)
    memory = ContactMemory()  # the rollout path gives the same rows
    np.testing.assert_array_equal(np.stack([memory.step(s, w) for s, w in steps]), feats)
    memory.reset()
    assert not memory.step(*steps[-1])[HAND_DIM : HAND_DIM + 3].any()


def test_contact_memory_fine_tune_matches_training_and_scales_the_new_lr(run, dataset, tmp_path):
    """init= adding contact_memory (and an EE memory beside it): the start equals the
    checkpoint; a rollout's memory vector is the training windows' one (EE part first);
    new_lr_scale multiplies only the added weights' learning rate."""
    from haco_policy.haco.contact import contact_features

    mem = {"memory_steps": 2, "memory_stride": 3, "contact_memory": True}
    out = train(dataset, tmp_path / "c0", init=run, config=mem, steps=1, lr=0.0, batch_size=4,
                progress=False)  # fmt: skip
    a, b = load(run), load(out)
    assert b.config.contact_memory and b.model.memory.in_features == 6 * 2 + 26
    obs = frame_obs(dataset, 10)
    np.testing.assert_array_equal(seeded_chunk(b, obs), seeded_chunk(a, obs))
    windows = TrainingWindows(dataset, b.config)
    n = int(windows.end[0])  # episode 0
    ep = dataset.episode(0)
    want = contact_features(ep["observation.state"], ep["observation.tactile.wrench"])
    np.testing.assert_array_equal(windows.inputs["memory"][:n, 12:], want)
    torch.manual_seed(0)
    b.reset()
    for i in range(n):
        b.act(frame_obs(dataset, i))
        np.testing.assert_array_equal(b._contact_now, want[i])

    base = dict(init=run, config={"contact_memory": True}, steps=1, lr=1e-3, batch_size=4,
                progress=False)  # fmt: skip
    moved = {}
    for scale in (1.0, 10.0):
        w = load(train(dataset, tmp_path / f"s{scale}", new_lr_scale=scale, **base))
        w0 = a.model.state_dict()
        moved[scale] = {
            k: float((v - w0[k]).abs().max()) if k in w0 else float(v.abs().max())
            for k, v in w.model.state_dict().items()
        }
    # Adam's first step moves each parameter by the learning rate (times the sign of its
    # gradient): 1e-3 for the checkpoint's weights, 1e-3 · scale for the added bias
    np.testing.assert_allclose(moved[10.0]["memory.bias"], 1e-2, rtol=1e-2)
    np.testing.assert_allclose(moved[1.0]["memory.bias"], 1e-3, rtol=1e-2)
    assert max(v for k, v in moved[10.0].items() if not k.startswith("memory.")) <= 1e-3 * 1.001
    # such a fine-tune resumes: 2 steps, then on to 4, equals 4 straight
    kw = dict(base, new_lr_scale=10.0, lr=1e-3, checkpoint_every=2)
    straight = train(dataset, tmp_path / "r4", **{**kw, "steps": 4})
    split = train(dataset, tmp_path / "r2", **{**kw, "steps": 2})
    train(dataset, split, **{**kw, "steps": 4, "resume": True, "config": None})
    sa = torch.load(straight / "train_state.pt", weights_only=True)["model"]
    sb = torch.load(split / "train_state.pt", weights_only=True)["model"]
    assert all(torch.equal(sa[k], sb[k]) for k in sa)
    with pytest.raises(TrainError, match="new_lr_scale applies"):
        train(dataset, tmp_path / "s", new_lr_scale=10.0, config=TINY, steps=1, progress=False)
    with pytest.raises(TrainError, match="new_lr_scale must be"):
        train(dataset, tmp_path / "s", new_lr_scale=0.0, **base)


def test_a_checkpoint_saved_twice_is_the_same_bytes(tmp_path):
    """The same model, config and stats give the same model.safetensors whatever the
    process: safetensors writes its metadata in hash order, which changes from one save to
    the next (a resumed run's final checkpoint differed from an uninterrupted one's there)."""
    from safetensors.torch import load as load_safetensors

    from haco_policy.haco import checkpoint
    from haco_policy.haco.config import HacoConfig
    from haco_policy.haco.model import HacoModel
    from haco_policy.haco.normalize import STAT_NAMES

    torch.manual_seed(0)
    cfg = HacoConfig.from_dict({**TINY, "cameras": []})
    model = HacoModel(cfg)
    stats = {k: np.zeros(3, np.float32) for k in STAT_NAMES}
    blobs = set()
    for k in range(12):
        out = checkpoint.save(tmp_path / f"c{k}", model, cfg, stats)
        blobs.add((out / checkpoint.WEIGHTS_FILE).read_bytes())
    assert len(blobs) == 1
    loaded = load_safetensors(blobs.pop())  # still a valid file, the same tensors
    assert all(torch.equal(loaded[f"model.{k}"], v) for k, v in model.state_dict().items())
