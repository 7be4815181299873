"""The HACo network on synthetic inputs: shapes, CGM identity at init, masks, RTC, flow."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from haco_bench.sim import constants as C
from haco_bench.spaces import ACTION_DIM, HAND_ACTION, HAND_Q_STATE, state_names
from haco_policy.haco import ABLATIONS, HacoConfig, HacoModel, flow, rtc
from haco_policy.haco.encoders import digit_chains
from haco_policy.haco.inputs import compliant_intent
from haco_policy.haco.layers import timestep_embedding

torch.set_num_threads(1)

TINY = dict(
    d_model=32, n_layers=2, n_heads=2, d_haptic=16, haptic_layers=1, image_size=16,
    cnn_channels=(8, 16), horizon=16, rtc_max_prefix=6, rtc_prefix=4, execute_steps=8,
    flow_steps=3, vocab_buckets=64,
)  # fmt: skip


def tiny(**kw) -> HacoConfig:
    return HacoConfig(**{**TINY, **kw})


def fake_batch(cfg: HacoConfig, b: int = 2, seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    s = cfg.image_size
    batch = {
        "state": torch.randn(b, 130, generator=g),
        "wrench": torch.randn(b, 10, cfg.history, 6, generator=g),
        "deform": torch.randn(b, 10, cfg.deform_size, cfg.deform_size, generator=g),
        "torque": torch.randn(b, cfg.history, 44, generator=g),
        "mask_tactile": torch.ones(b, 10),
        "mask_torque": torch.ones(b, 44),
        "instruction": torch.randint(0, cfg.vocab_buckets, (b, 8), generator=g),
        "target": torch.randn(b, cfg.horizon, cfg.y_dim, generator=g),
        "valid": torch.ones(b, cfg.horizon, dtype=torch.bool),
    }
    if cfg.views:
        batch["images"] = torch.randint(0, 256, (b, len(cfg.views), s, s, 3), generator=g).to(
            torch.uint8
        )
    return batch


def activate(model: HacoModel, seed: int = 0) -> HacoModel:
    """Randomise the zero-initialised AdaLN layers (not the CGM gates): a model whose
    blocks mix tokens, as after training."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for name, p in model.named_parameters():
            if "ada" in name:
                p.copy_(0.1 * torch.randn(p.shape, generator=g))
    return model


def velocity(model: HacoModel, batch, seed: int = 1) -> torch.Tensor:
    cfg = model.config
    g = torch.Generator().manual_seed(seed)
    b = len(batch["state"])
    y = torch.randn(b, cfg.horizon, cfg.y_dim, generator=g)
    t = torch.rand(b, generator=g)
    mask = rtc.prefix_mask(torch.arange(b) % (cfg.rtc_max_prefix + 1), cfg.horizon)
    return model.velocity(y, t, model.condition(batch), mask)


# --------------------------------------------------------------------------------- config
def test_config_round_trip_and_errors():
    cfg = tiny(no_cis=True, cameras=("ego",))
    assert HacoConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ValueError, match=r"unknown HacoConfig keys \['d_modle'\]"):
        HacoConfig.from_dict({"d_modle": 3})
    with pytest.raises(ValueError, match="exclude each other"):
        tiny(tactile_only=True, torque_only=True)
    with pytest.raises(ValueError, match="at most one compliance-grounding ablation"):
        tiny(cgm_no_gate=True, visuo_haptic_fusion=True)
    with pytest.raises(ValueError, match="no_haptics leaves nothing"):
        tiny(no_haptics=True, cgm_no_gate=True)
    with pytest.raises(ValueError, match="rtc_prefix must be in"):
        tiny(rtc_prefix=7)
    for bad in (-0.1, float("nan"), float("inf"), "1", True):
        with pytest.raises(ValueError, match="noise_scale must be a number in"):
            tiny(noise_scale=bad)
    assert tiny(noise_scale=1).noise_scale == 1.0 and HacoConfig().noise_scale == 1.0
    assert tiny(nominal_no_cis=True).target_key == "action.nominal"
    assert tiny(nominal_no_cis=True).y_dim == tiny(no_cis=True).y_dim == ACTION_DIM
    assert tiny().y_dim == ACTION_DIM + 44 and tiny(no_wrist_cameras=True).views == ("ego",)
    assert set(ABLATIONS.values()) <= {f.name for f in dataclasses.fields(HacoConfig)}


@pytest.mark.parametrize("flag", [None, *ABLATIONS.values()])
def test_every_ablation_builds_and_gives_shapes(flag):
    cfg = tiny(**({flag: True} if flag else {}))
    torch.manual_seed(0)
    model = HacoModel(cfg)
    batch = fake_batch(cfg)
    assert velocity(model, batch).shape == (2, cfg.horizon, cfg.y_dim)
    loss, logs = model(batch, torch.Generator().manual_seed(0))
    assert loss.ndim == 0 and torch.isfinite(loss) and ("loss_intent" in logs) == cfg.use_cis
    out = model.sample(batch, torch.Generator().manual_seed(0))
    assert out.shape == (2, cfg.horizon, cfg.y_dim) and torch.isfinite(out).all()
    no_cgm = ("no_haptics", "visuo_haptic_fusion", "action_suffix_fusion")
    assert (model.cgm is None) == (flag in no_cgm)
    assert (model.haptic is None) == (flag == "no_haptics")


# ------------------------------------------------------------------------------------ CGM
def test_cgm_at_init_is_exactly_the_no_haptics_path():
    """Exactly (torch.equal), fresh or with trained-looking DiT weights: only the zero
    gates keep the haptic path shut."""
    for trained in (False, True):
        torch.manual_seed(0)
        full = HacoModel(tiny())
        if trained:
            activate(full)
        bare = HacoModel(tiny(no_haptics=True))
        missing, unexpected = bare.load_state_dict(full.state_dict(), strict=False)
        assert not missing and all(k.startswith(("haptic.", "cgm.")) for k in unexpected)
        batch = fake_batch(full.config)
        assert torch.equal(velocity(full, batch), velocity(bare, batch))
        g1, g2 = torch.Generator().manual_seed(5), torch.Generator().manual_seed(5)
        assert torch.equal(full.sample(batch, g1), bare.sample(batch, g2))
    with torch.no_grad():  # an opened gate changes the output: the haptic path is live
        for layer in full.cgm.layers:
            layer.alpha.fill_(0.5)
    assert not torch.equal(velocity(full, batch), velocity(bare, batch))


def test_gradients_reach_every_gate():
    torch.manual_seed(0)
    model = HacoModel(tiny())
    loss, _ = model(fake_batch(model.config), torch.Generator().manual_seed(0))
    loss.backward()
    grads = [layer.alpha.grad for layer in model.cgm.layers]
    assert all(g is not None and float(g.abs()) > 0 for g in grads)
    assert model.cgm.gates() == [0.0] * model.config.n_layers


def test_masks_remove_dropped_channels():
    torch.manual_seed(0)
    model = activate(HacoModel(tiny()))
    with torch.no_grad():
        for layer in model.cgm.layers:
            layer.alpha.fill_(0.7)
    batch = fake_batch(model.config)
    batch["mask_tactile"][:, 3] = 0  # pad 3's readings dropped, as the env zeros them
    batch["wrench"][:, 3] = batch["deform"][:, 3] = 0
    ref = velocity(model, batch)
    noisy = dict(batch)  # whatever sits in a dropped channel is ignored
    noisy["wrench"], noisy["deform"] = batch["wrench"].clone(), batch["deform"].clone()
    noisy["wrench"][:, 3] += 5.0
    noisy["deform"][:, 3] += 5.0
    assert torch.allclose(velocity(model, noisy), ref, atol=1e-6)
    # every haptic channel dropped: CGM adds nothing, open gates or not
    dead = dict(batch, mask_tactile=torch.zeros(2, 10), mask_torque=torch.zeros(2, 44))
    bare = HacoModel(tiny(no_haptics=True))
    bare.load_state_dict(model.state_dict(), strict=False)
    assert torch.equal(velocity(model, dead), velocity(bare, dead))


def test_haptic_dropout_masks_whole_training_samples():
    """haptic_dropout p: about p of a training batch's samples lose every haptic channel
    (both masks zeroed, as a missing sensor's are), the others keep theirs; at 0 the batch
    and the loss are what they were (no extra draw)."""
    seen = []

    def run(cfg: HacoConfig, batch: dict) -> float:
        torch.manual_seed(0)
        model = HacoModel(cfg)
        inner = model.condition
        model.condition = lambda b: seen.append(b) or inner(b)
        loss, _ = model(batch, generator=torch.Generator().manual_seed(3))
        return loss.item()

    batch = fake_batch(tiny(), b=400)
    plain = run(tiny(), batch)
    assert seen[-1] is batch
    assert run(tiny(haptic_dropout=0.0), batch) == plain
    run(tiny(haptic_dropout=0.5), batch)
    tac, tau = seen[-1]["mask_tactile"], seen[-1]["mask_torque"]
    dropped = tac.sum(1) == 0
    assert torch.equal(tau.sum(1) == 0, dropped)  # both modalities go together
    assert torch.equal(tac[~dropped], batch["mask_tactile"][~dropped])
    assert 0.4 < float(dropped.float().mean()) < 0.6
    assert torch.equal(batch["mask_tactile"], torch.ones(400, 10))  # the caller's batch kept
    with pytest.raises(ValueError, match="haptic_dropout must be a number in"):
        tiny(haptic_dropout=1.5)


# ------------------------------------------------------------------------------------ RTC
def test_sampling_reproduces_the_prefix_exactly():
    torch.manual_seed(0)
    model = activate(HacoModel(tiny()))
    batch = fake_batch(model.config)
    prefix = torch.randn(2, 4, model.config.y_dim)
    out = model.sample(batch, torch.Generator().manual_seed(0), prefix)
    assert torch.equal(out[:, :4], prefix)
    free = model.sample(batch, torch.Generator().manual_seed(0))  # same noise, no prefix
    assert not torch.allclose(out[:, 4:], free[:, 4:])  # the prefix conditions the rest


def test_noise_scale_is_the_sampling_temperature():
    torch.manual_seed(0)
    model = activate(HacoModel(tiny()))
    batch = fake_batch(model.config)

    def sample(scale: float, seed: int) -> torch.Tensor:
        model.config = dataclasses.replace(model.config, noise_scale=scale)
        return model.sample(batch, torch.Generator().manual_seed(seed))

    assert not torch.allclose(sample(1.0, 0), sample(1.0, 1))
    assert torch.equal(sample(0.0, 0), sample(0.0, 1))  # deterministic given the inputs
    v = lambda scale: torch.stack([sample(scale, s) for s in range(8)]).var(0).mean()  # noqa: E731
    assert v(0.0) == 0 < v(0.3) < v(1.0)


def test_training_prefix_and_loss_weights():
    g = torch.Generator().manual_seed(0)
    d = rtc.sample_prefix_len(4000, 12, g)
    assert int(d.min()) == 0 and int(d.max()) == 12  # U{0..12}, both ends reachable
    mask = rtc.prefix_mask(torch.tensor([0, 3]), 6)
    assert mask.tolist() == [[False] * 6, [True] * 3 + [False] * 3]
    valid = torch.tensor([[True] * 6, [True] * 5 + [False]])
    assert rtc.loss_weights(mask, valid).tolist() == [[1.0] * 6, [0, 0, 0, 1, 1, 0]]
    noisy, data = torch.zeros(2, 6, 3), torch.ones(2, 6, 3)
    assert torch.equal(rtc.condition_on_prefix(noisy, data, mask)[1, :, 0], mask[1].float())


# ----------------------------------------------------------------------------------- flow
def test_flow_convention():
    noise, data = torch.zeros(1, 2, 1), torch.ones(1, 2, 1)
    assert torch.equal(flow.interpolate(noise, data, torch.tensor([0.0])), noise)  # t=0 noise
    assert torch.equal(flow.interpolate(noise, data, torch.tensor([1.0])), data)  # t=1 data
    assert torch.equal(flow.target_velocity(noise, data), data - noise)
    exact = flow.euler_sample(lambda y, t: data - noise, noise, 5)  # straight path
    assert torch.allclose(exact, data)


def test_flow_sampler_learns_two_gaussians():
    """A small velocity MLP trained by flow matching on two 2-D Gaussians at x = ±2:
    samples cover both modes evenly, with the right means and spreads."""
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(0)
    net = torch.nn.Sequential(
        torch.nn.Linear(2 + 16, 128), torch.nn.GELU(), torch.nn.Linear(128, 128), torch.nn.GELU(),
        torch.nn.Linear(128, 2),
    )  # fmt: skip
    v = lambda y, t: net(torch.cat([y[:, 0], timestep_embedding(t, 16)], -1))[:, None]  # noqa: E731
    opt = torch.optim.Adam(net.parameters(), 3e-3)
    centers = torch.tensor([[-2.0, 0.0], [2.0, 0.0]])
    for _ in range(1500):
        data = centers[torch.randint(0, 2, (256,), generator=g)] + 0.3 * torch.randn(
            256, 2, generator=g
        )
        data = data[:, None]
        noise, t = flow.sample_noise(data.shape, g), flow.sample_time(256, g)
        loss = (
            (v(flow.interpolate(noise, data, t), t) - flow.target_velocity(noise, data)) ** 2
        ).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        s = flow.euler_sample(v, flow.sample_noise((2000, 1, 2), g), 10)[:, 0]
    left, right = s[s[:, 0] < 0], s[s[:, 0] >= 0]
    assert 0.4 < len(left) / len(s) < 0.6
    assert torch.allclose(left.mean(0), torch.tensor([-2.0, 0.0]), atol=0.2)
    assert torch.allclose(right.mean(0), torch.tensor([2.0, 0.0]), atol=0.2)
    assert float(left[:, 1].std()) < 0.5 and float(right[:, 1].std()) < 0.5


# --------------------------------------------------------------------------- index tables
def test_hand_indices_and_digit_chains():
    names = state_names()
    assert [names[i] for i in HAND_Q_STATE] == [f"{j}_q" for j in C.HAND_JOINT_NAMES]
    action = np.arange(62, dtype=np.float32)
    state = np.zeros(130, np.float32)
    assert np.array_equal(compliant_intent(action, state), action[HAND_ACTION])
    chains = digit_chains()
    assert sorted(i for c in chains for i in c) == list(range(44))
    for pad, chain in zip(C.PAD_GEOMS, chains, strict=True):
        side, digit = pad.split("_")[:2]
        assert all(C.HAND_JOINT_NAMES[i].startswith(f"{side}_{digit}") for i in chain)


def test_public_names_resolve():
    import haco_policy.haco as haco

    assert all(getattr(haco, name) is not None for name in haco.__all__)


def test_resize_views_is_an_area_mean():
    from haco_policy.haco.inputs import resize_views

    img = np.random.default_rng(0).integers(0, 256, (2, 8, 8, 3), dtype=np.uint8)
    block = img.reshape(2, 4, 2, 4, 2, 3).astype(float).mean(axis=(2, 4))
    out = resize_views(img, 4)
    assert out.dtype == np.uint8 and out.shape == (2, 4, 4, 3)
    assert np.abs(out - block).max() <= 0.5
    assert resize_views(img, 8) is img and resize_views(img, 3).shape == (2, 3, 3, 3)
