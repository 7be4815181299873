"""The decoded-windows cache: a cached load gives the very windows a decode gives, a
changed dataset or decode setting misses, and training from it is bit-identical."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
import torch

from haco_bench.data import content_hash, load_dataset
from haco_policy.haco import window_cache
from haco_policy.haco.windows import TrainingWindows
from haco_policy.train import resolve_config, train

torch.set_num_threads(1)
TINY = dict(d_model=32, n_layers=2, n_heads=2, d_haptic=16, haptic_layers=1, image_size=16,
            cnn_channels=[8, 16], horizon=8, rtc_max_prefix=4, rtc_prefix=2, execute_steps=4,
            flow_steps=2, vocab_buckets=64)  # fmt: skip


@pytest.fixture
def data(tiny_dataset, tmp_path):
    root = tmp_path / "data"
    shutil.copytree(tiny_dataset.root, root)
    return load_dataset(root)


def _same(a, b) -> None:
    for k in TrainingWindows.STATE:
        x, y = getattr(a, k), getattr(b, k)
        if isinstance(x, dict):
            assert x.keys() == y.keys()
            for j in x:
                assert (
                    np.array_equal(x[j], y[j]) and np.asarray(x[j]).dtype == np.asarray(y[j]).dtype
                )
        elif isinstance(x, np.ndarray):
            assert np.array_equal(x, y) and x.dtype == y.dtype, k
        else:
            assert x == y, k


def test_a_cached_load_is_the_decoded_windows(data, monkeypatch):
    cfg = resolve_config(TINY, data, "haco")
    first = TrainingWindows(data, cfg, decision_weight=3.0)
    path = window_cache.cache_dir(data, cfg, 3.0)
    assert (path / "meta.json").is_file()
    calls = []
    monkeypatch.setattr(TrainingWindows, "_decode", lambda *a: calls.append(a))
    second = TrainingWindows(data, cfg, decision_weight=3.0)
    assert calls == []  # loaded, not decoded
    _same(first, second)
    rng_a, rng_b = np.random.default_rng(0), np.random.default_rng(0)
    for x, y in zip(first.sample(8, rng_a).values(), second.sample(8, rng_b).values(), strict=True):
        assert torch.equal(x, y)
    # other decode settings, or another decision weight: other keys
    assert (
        window_cache.cache_dir(data, resolve_config({**TINY, "image_size": 8}, data, "haco"), 3.0)
        != path
    )
    assert window_cache.cache_dir(data, cfg, 1.0) != path
    # a training-only setting shares the decode
    assert (
        window_cache.cache_dir(data, resolve_config({**TINY, "d_model": 64}, data, "haco"), 3.0)
        == path
    )


def test_a_changed_dataset_misses_and_the_cache_can_be_off(
    data, tiny_dataset, tmp_path, monkeypatch
):
    cfg = resolve_config(TINY, data, "haco")
    path = window_cache.cache_dir(data, cfg, 1.0)
    other = tmp_path / "other"
    shutil.copytree(tiny_dataset.root, other)
    info = other / "meta" / "info.json"
    info.write_text(info.read_text().replace('"fps": 20', '"fps": 20 '))  # same json: same key
    other_path = window_cache.cache_dir(load_dataset(other), cfg, 1.0)
    assert other_path == window_cache.cache_dir(load_dataset(other), cfg, 1.0)
    data_file = sorted((other / "data").rglob("*.parquet"))[0]
    data_file.write_bytes(data_file.read_bytes())  # rewritten (e.g. damaged): a miss
    assert window_cache.cache_dir(load_dataset(other), cfg, 1.0) != other_path
    ep = sorted((other / "meta" / "episodes").rglob("*.parquet"))[0]
    ep.write_bytes(ep.read_bytes() + b"\0")  # another episode table: another key
    assert content_hash(other) != content_hash(data.root)
    monkeypatch.setenv(window_cache.CACHE_ENV, "0")
    TrainingWindows(data, cfg)
    assert not path.exists()


def test_training_from_the_cache_is_bit_identical(data, tmp_path):
    kw = dict(config=TINY, steps=3, batch_size=4, seed=0, progress=False)
    a = train(data.root, tmp_path / "a", **kw)  # decodes and writes the cache
    b = train(data.root, tmp_path / "b", **kw)  # loads it
    wa = torch.load(a / "train_state.pt", weights_only=False)["model"]
    wb = torch.load(b / "train_state.pt", weights_only=False)["model"]
    assert all(torch.equal(wa[k], wb[k]) for k in wa)
    assert (a / "model.safetensors").read_bytes() == (b / "model.safetensors").read_bytes()
