"""haco_bench.data: LeRobot v3 layout, bitwise round trip, stats, crash atomicity, resume,
and a one-line CorruptDataset for every kind of damage."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

import haco_bench.data as hd
from haco_bench.data import (
    CorruptDataset,
    DatasetWriter,
    build_features,
    codec,
    load_dataset,
    recorded_observation,
    step_frame,
)
from haco_bench.data import writer as writer_mod
from haco_bench.envs.base import HACoEnv
from haco_bench.errors import HacoError
from haco_bench.expert import hold_action
from tests.conftest import REPO

FPS = 20
TASK = "unscrew the cap"
LENGTHS = (5, 3)
REFERENCE = REPO.parent / "shared" / "reference" / "lerobot-v3-format.md"


@pytest.fixture(scope="module")
def recording():
    """Features and two short episodes of real observations (ego camera, 32 px)."""
    env = HACoEnv(task="unscrew_cap", cameras=("ego",), image_size=32)
    features = build_features(env.observation_space)
    episodes = []
    for seed, n in enumerate(LENGTHS):
        obs, _ = env.reset(seed=seed)
        frames = []
        for _ in range(n):
            action = hold_action(env).astype(np.float32)
            nominal = action + np.float32(0.01)  # "penetrating" nominal, distinct from action
            nxt, *_ = env.step(action)
            frames.append(
                step_frame(obs, action=action, action_nominal=nominal, state_next=nxt["state"])
            )
            obs = nxt
        episodes.append(frames)
    env.close()
    return features, episodes


def _write(root: Path, features, episodes, **kw) -> DatasetWriter:
    w = DatasetWriter(
        root, features, FPS, "haco_bimanual", [TASK], {"git_sha": "abc", "dirty": False}
    )
    for seed, frames in enumerate(episodes):
        w.add_episode(
            frames,
            seed=100 + seed,
            success=seed == 0,
            failure=None if seed == 0 else "drop",
            task=TASK,
        )
    return w


@pytest.fixture
def root(tmp_path, recording) -> Path:
    features, episodes = recording
    _write(tmp_path / "ds", features, episodes)
    return tmp_path / "ds"


# -------------------------------------------------------------------------- features
def test_features_from_env_space(recording):
    features, _ = recording
    assert list(features)[-5:] == [
        "timestamp",
        "frame_index",
        "episode_index",
        "index",
        "task_index",
    ]
    assert features["observation.images.ego"] == {
        "dtype": "image", "shape": [32, 32, 3], "names": ["height", "width", "channels"]
    }  # fmt: skip
    want = {
        "observation.state": [130], "observation.state_next": [130],
        "observation.tactile.wrench": [10, 9, 6], "observation.tactile.deform": [10, 16, 16],
        "observation.torque": [9, 44], "observation.masks.tactile": [10],
        "observation.masks.torque": [44], "action": [62], "action.nominal": [62],
    }  # fmt: skip
    for key, shape in want.items():
        assert features[key]["shape"] == shape and features[key]["dtype"] == "float32", key
    for key in ("action", "observation.state", "observation.masks.torque"):
        names = features[key]["names"]
        assert len(names) == features[key]["shape"][0] and len(set(names)) == len(names), key
    assert features["action"]["names"][:4] == [
        "left_ee_pos_x",
        "left_ee_pos_y",
        "left_ee_pos_z",
        "left_ee_rot6d_0",
    ]
    assert features["action"]["names"][18] == "left_hand_q_thumb_CMC_FE"
    assert features["observation.state"]["names"][0] == "left_shoulder_pan_q"
    assert features["observation.state"]["names"][56] == "left_shoulder_pan_qdot"
    assert features["observation.state"]["names"][112:115] == [
        "left_ee_pos_x",
        "left_ee_pos_y",
        "left_ee_pos_z",
    ]
    assert features["observation.tactile.wrench"]["names"] == ["pad", "time", "wrench"]
    assert features["observation.torque"]["names"] == ["time", "joint"]
    env_no_cam = build_features(HACoEnv(task="unscrew_cap", cameras=()).observation_space)
    assert not any(k.startswith("observation.images") for k in env_no_cam)


def test_all_names_resolve():
    assert len(set(hd.__all__)) == len(hd.__all__)
    for name in hd.__all__:
        assert getattr(hd, name, None) is not None, name
    assert issubclass(CorruptDataset, HacoError) and issubclass(CorruptDataset, ValueError)


# ------------------------------------------------------------------------ round trip
def test_round_trip_is_bitwise(root, recording):
    features, episodes = recording
    ds = load_dataset(root)
    assert len(ds) == sum(LENGTHS) and ds.num_episodes == 2 and ds.tasks == [TASK]
    i = 0
    for k, frames in enumerate(episodes):
        ep = ds.episode(k)
        for key in frames[0]:
            want = np.stack([f[key] for f in frames])
            assert ep[key].dtype == want.dtype and np.array_equal(ep[key], want), (k, key)
        for j, f in enumerate(frames):
            got = ds.frame(i)
            for key, value in f.items():
                assert got[key].shape == tuple(features[key]["shape"]) and np.array_equal(
                    got[key], value
                )
            assert (
                got["frame_index"][0] == j and got["index"][0] == i and got["episode_index"][0] == k
            )
            assert got["timestamp"][0] == np.float32(j / FPS) and got["task"] == TASK
            i += 1
    assert ds.frame(0)["observation.images.ego"].dtype == np.uint8
    rows = ds.episodes.to_pylist()
    assert [(r["success"], r["failure"], r["seed"], r["length"]) for r in rows] == [
        (True, None, 100, 5), (False, "drop", 101, 3)
    ]  # fmt: skip
    assert ds.info["provenance"] == {"git_sha": "abc", "dirty": False}
    with pytest.raises(IndexError):
        ds.frame(len(ds))


def test_recorded_observation_is_the_env_observation_a_frame_was_made_from():
    env = HACoEnv(task="unscrew_cap", cameras=("ego",), image_size=32)
    obs, _ = env.reset(seed=0)
    action = hold_action(env).astype(np.float32)
    nxt, *_ = env.step(action)
    env.close()
    frame = step_frame(obs, action=action, action_nominal=action, state_next=nxt["state"])
    got = recorded_observation(frame)
    assert set(got) == set(obs) and all(np.array_equal(got[k], obs[k]) for k in obs)


def test_writer_rejects_bad_frames(tmp_path, recording):
    features, episodes = recording
    w = DatasetWriter(tmp_path / "ds", features, FPS, "haco_bimanual", [TASK])
    bad = [dict(f) for f in episodes[0]]
    bad[1]["action"] = np.zeros(61, np.float32)
    with pytest.raises(
        ValueError, match=r"feature 'action' must have shape \(62,\), got \[\(61,\), \(62,\)\]"
    ):
        w.add_episode(bad, seed=0, success=False, failure=None, task=TASK)
    missing = [{k: v for k, v in f.items() if k != "observation.torque"} for f in episodes[0]]
    with pytest.raises(
        ValueError, match=r"frame 0 keys differ from the features: missing \['observation.torque'\]"
    ):
        w.add_episode(missing, seed=0, success=False, failure=None, task=TASK)
    with pytest.raises(ValueError, match="at least one frame"):
        w.add_episode([], seed=0, success=False, failure=None, task=TASK)
    assert w.num_episodes == 0 and load_dataset(tmp_path / "ds").num_episodes == 0


# ----------------------------------------------------------------------------- stats
def test_stats_fields_shapes_and_values(root, recording):
    _, episodes = recording
    ds = load_dataset(root)
    frames = [f for ep in episodes for f in ep]
    shapes = {
        "observation.images.ego": (3, 1, 1), "observation.state": (130,), "action": (62,),
        "observation.tactile.wrench": (6,), "observation.tactile.deform": (16,),
        "observation.torque": (44,), "timestamp": (1,), "index": (1,),
    }  # fmt: skip
    for key, shape in shapes.items():
        s = ds.stats[key]
        assert set(s) == set(hd.STAT_NAMES), key
        assert s["count"].shape == (1,) and s["count"][0] == sum(LENGTHS), key
        for name in hd.STAT_NAMES:
            if name != "count":
                assert s[name].shape == shape, (key, name)
    actions = np.stack([f["action"] for f in frames]).astype(np.float64)
    np.testing.assert_allclose(ds.stats["action"]["mean"], actions.mean(0), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(ds.stats["action"]["std"], actions.std(0), rtol=1e-9, atol=1e-12)
    np.testing.assert_array_equal(ds.stats["action"]["min"], actions.min(0))
    wrench = (
        np.stack([f["observation.tactile.wrench"] for f in frames])
        .reshape(-1, 6)
        .astype(np.float64)
    )
    np.testing.assert_allclose(
        ds.stats["observation.tactile.wrench"]["mean"], wrench.mean(0), atol=1e-9
    )
    img = np.stack([f["observation.images.ego"] for f in frames]).reshape(-1, 3) / 255.0
    np.testing.assert_allclose(
        ds.stats["observation.images.ego"]["mean"].ravel(), img.mean(0), atol=1e-12
    )
    # dataset quantiles: counts-weighted average of the episodes' quantiles (as LeRobot)
    medians = [
        np.median(np.stack([f["observation.images.ego"] for f in ep]).reshape(-1, 3) / 255.0, 0)
        for ep in episodes
    ]
    want_q50 = sum(n * m for n, m in zip(LENGTHS, medians, strict=True)) / sum(LENGTHS)
    np.testing.assert_allclose(
        ds.stats["observation.images.ego"]["q50"].ravel(), want_q50, atol=1e-12
    )
    np.testing.assert_allclose(ds.stats["timestamp"]["max"], [np.float32((max(LENGTHS) - 1) / FPS)])
    ep1 = ds.episode_stats(1)
    np.testing.assert_allclose(ep1["action"]["mean"], actions[LENGTHS[0] :].mean(0), atol=1e-12)
    assert ep1["index"]["min"][0] == LENGTHS[0] and ep1["index"]["max"][0] == sum(LENGTHS) - 1


# ------------------------------------------------------------------- crash and resume
def test_crash_between_data_and_meta_keeps_committed_episodes(root, recording, monkeypatch):
    features, episodes = recording
    w = DatasetWriter(root, features, FPS, "haco_bimanual", [TASK])
    assert w.existing_episodes() == {0: 100, 1: 101}

    def crash(*args, **kwargs):
        raise KeyboardInterrupt("killed between the data file and the meta")

    with monkeypatch.context() as m:
        m.setattr(w, "_commit_meta", crash)
        with pytest.raises(KeyboardInterrupt):
            w.add_episode(episodes[1], seed=102, success=False, failure="crush", task="other task")
    orphan = root / "data/chunk-000/file-002.parquet"
    assert orphan.is_file()
    ds = load_dataset(root)  # the meta is the truth: the orphan is not an episode
    assert ds.num_episodes == 2 and len(ds) == sum(LENGTHS) and ds.tasks == [TASK]
    assert w.num_episodes == 2 and w.existing_episodes() == {0: 100, 1: 101}
    # the next add_episode overwrites the orphan with its own frames
    assert w.add_episode(episodes[0], seed=103, success=True, failure=None, task=TASK) == 2
    ds = load_dataset(root)
    assert ds.num_episodes == 3 and ds.episodes.column("seed").to_pylist() == [100, 101, 103]
    assert np.array_equal(ds.episode(2)["action"], np.stack([f["action"] for f in episodes[0]]))


def test_reopening_sets_orphans_aside_and_resumes(root, recording, monkeypatch):
    features, episodes = recording
    w = DatasetWriter(root, features, FPS, "haco_bimanual", [TASK])
    monkeypatch.setattr(w, "_commit_meta", lambda *a: (_ for _ in ()).throw(OSError("disk full")))
    with pytest.raises(OSError):
        w.add_episode(episodes[1], seed=102, success=False, failure=None, task=TASK)
    orphan = (root / "data/chunk-000/file-002.parquet").read_bytes()
    w2 = DatasetWriter(root, features, FPS, "haco_bimanual", [TASK], {"git_sha": "def"})
    assert not (root / "data/chunk-000/file-002.parquet").exists()  # LeRobot globs data/*/*
    kept = root / "quarantine/data/chunk-000/file-002.parquet"  # moved, never deleted
    assert w2.set_aside == [kept] and kept.read_bytes() == orphan
    assert sorted(p.name for p in root.rglob("*") if p.is_file() and p.name.startswith(".")) == []
    assert w2.existing_episodes() == {0: 100, 1: 101}
    assert (
        w2.add_episode(episodes[1], seed=102, success=False, failure=None, task="second task") == 2
    )
    ds = load_dataset(root)
    assert ds.num_episodes == 3 and ds.tasks == [TASK, "second task"]
    assert (
        ds.frame(len(ds) - 1)["task"] == "second task"
        and ds.frame(len(ds) - 1)["task_index"][0] == 1
    )
    assert ds.info["provenance"] == {
        "git_sha": "abc",
        "dirty": False,
        "resumed": [{"git_sha": "def"}],
    }
    assert ds.stats["action"]["count"][0] == sum(LENGTHS) + LENGTHS[1]


def test_crash_inside_meta_is_reported_then_repaired(root, recording, monkeypatch):
    features, episodes = recording
    w = DatasetWriter(root, features, FPS, "haco_bimanual", [TASK])
    real = writer_mod.layout.atomic_write_json

    def no_info(path, obj):
        if path.name == "info.json":
            raise KeyboardInterrupt("killed before info.json")
        real(path, obj)

    monkeypatch.setattr(writer_mod.layout, "atomic_write_json", no_info)
    with pytest.raises(KeyboardInterrupt):
        w.add_episode(episodes[1], seed=102, success=False, failure=None, task=TASK)
    monkeypatch.undo()
    with pytest.raises(
        CorruptDataset, match="meta/episodes lists 3 episodes but meta/info.json total_episodes=2"
    ):
        load_dataset(root)
    w2 = DatasetWriter(root, features, FPS, "haco_bimanual", [TASK])  # repairs on open
    assert w2.existing_episodes() == {0: 100, 1: 101}
    ds = load_dataset(root)
    assert ds.num_episodes == 2 and ds.stats["action"]["count"][0] == sum(LENGTHS)


def test_reopening_with_other_settings_fails(root, recording):
    features, _ = recording
    other = {k: v for k, v in features.items() if k != "action.nominal"}
    with pytest.raises(
        CorruptDataset, match=r"other features \(first differing key 'action.nominal'\)"
    ):
        DatasetWriter(root, other, FPS, "haco_bimanual", [TASK])
    with pytest.raises(CorruptDataset, match="other fps"):
        DatasetWriter(root, features, 30, "haco_bimanual", [TASK])


# ------------------------------------------------------------------------- corruption
def _edit_info(root: Path, fn) -> None:
    path = root / "meta/info.json"
    info = json.loads(path.read_text())
    fn(info)
    path.write_text(json.dumps(info))


def _edit_episodes(root: Path, column: str, values) -> None:
    path = root / "meta/episodes/chunk-000/file-000.parquet"
    t = pq.read_table(path)
    t = t.set_column(
        t.column_names.index(column), column, pa.array(values, t.schema.field(column).type)
    )
    pq.write_table(t, path)


def _truncate(root: Path) -> None:
    path = root / "data/chunk-000/file-001.parquet"
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


def _set_shape(key, shape):
    return lambda info: info["features"][key].__setitem__("shape", shape)


CORRUPTIONS = {
    "truncated data parquet": (
        _truncate,
        r"data/chunk-000/file-001\.parquet is unreadable \(truncated or not parquet\): .*magic bytes",
    ),
    "missing info.json": (lambda r: (r / "meta/info.json").unlink(), r"missing meta/info\.json \("),
    "info.json not JSON": (
        lambda r: (r / "meta/info.json").write_text("{oops"),
        "meta/info.json is not valid JSON",
    ),
    "old codebase version": (
        lambda r: _edit_info(r, lambda i: i.__setitem__("codebase_version", "v2.1")),
        r"codebase_version is 'v2\.1', expected 'v3\.0'",
    ),
    "missing tasks": (
        lambda r: (r / "meta/tasks.parquet").unlink(),
        r"missing meta/tasks\.parquet$",
    ),
    "missing episodes": (
        lambda r: shutil.rmtree(r / "meta/episodes"),
        r"missing meta/episodes/chunk-000/file-000\.parquet$",
    ),
    "missing stats": (lambda r: (r / "meta/stats.json").unlink(), r"missing meta/stats\.json$"),
    "missing data file": (
        lambda r: (r / "data/chunk-000/file-000.parquet").unlink(),
        r"data/chunk-000/file-000\.parquet \(episodes \[0\]\) is missing",
    ),
    "state shape mismatch": (
        lambda r: _edit_info(r, _set_shape("observation.state", [129])),
        r"feature 'observation\.state' is stored as fixed_size_list<element: float>\[130\] but meta/info\.json says float32 \[129\]",
    ),
    "wrench shape mismatch": (
        lambda r: _edit_info(r, _set_shape("observation.tactile.wrench", [10, 6, 9])),
        r"feature 'observation\.tactile\.wrench' is stored as .* but meta/info\.json says float32 \[10, 6, 9\]",
    ),
    "dtype mismatch": (
        lambda r: _edit_info(r, lambda i: i["features"]["action"].__setitem__("dtype", "float64")),
        r"feature 'action' is stored as fixed_size_list<element: float>\[62\] but meta/info\.json says float64 \[62\]",
    ),
    "image shape mismatch": (
        lambda r: _edit_info(r, _set_shape("observation.images.ego", [64, 64, 3])),
        r"image 'observation\.images\.ego' is stored \[32, 32, 3\] but meta/info\.json says \[64, 64, 3\]",
    ),
    "total_frames mismatch": (
        lambda r: _edit_info(r, lambda i: i.__setitem__("total_frames", 9)),
        r"episode lengths sum to 8 frames but meta/info\.json total_frames=9",
    ),
    "total_episodes mismatch": (
        lambda r: _edit_info(r, lambda i: i.__setitem__("total_episodes", 3)),
        r"meta/episodes lists 2 episodes but meta/info\.json total_episodes=3",
    ),
    "total_tasks mismatch": (
        lambda r: _edit_info(r, lambda i: i.__setitem__("total_tasks", 2)),
        r"meta/tasks\.parquet has 1 tasks but total_tasks=2",
    ),
    "episode range gap": (
        lambda r: _edit_episodes(r, "dataset_from_index", [0, 6]),
        r"episode 1 spans frames \[6, 8\) with length 3, expected \[5, 8\)",
    ),
    "episode length vs data": (
        lambda r: (
            _edit_episodes(r, "length", [4, 4]),
            _edit_episodes(r, "dataset_to_index", [4, 8]),
            _edit_episodes(r, "dataset_from_index", [0, 4]),
        ),
        r"data/chunk-000/file-000\.parquet holds 5 rows of episode 0, expected frames \[0, 4\) in order",
    ),  # fmt: skip
}


@pytest.mark.parametrize("case", list(CORRUPTIONS))
def test_corrupt_dataset_one_line_reason(root, case):
    damage, pattern = CORRUPTIONS[case]
    load_dataset(root)  # intact first
    damage(root)
    with pytest.raises(CorruptDataset) as err:
        load_dataset(root)
    msg = str(err.value)
    assert "\n" not in msg and msg.startswith(f"corrupt dataset {root}: "), msg
    assert re.search(pattern, msg), msg


# ------------------------------------------------------------------ LeRobot v3 layout
def _reference_tokens(section: str) -> list[str]:
    """Backticked names in one '## ' section of the LeRobot reference (key before any ':')."""
    text = REFERENCE.read_text()
    body = text.split(f"## {section}\n", 1)[1].split("\n## ", 1)[0]
    return [re.split(r"[:\s]", t, maxsplit=1)[0] for t in re.findall(r"`([^`]+)`", body)]


def test_layout_matches_lerobot_v3_reference(root, recording):
    features, _ = recording
    for rel in ("meta/info.json", "meta/stats.json", "meta/tasks.parquet",
                "meta/episodes/chunk-000/file-000.parquet", "data/chunk-000/file-000.parquet",
                "data/chunk-000/file-001.parquet"):  # fmt: skip
        assert (root / rel).is_file(), rel
    info = json.loads((root / "meta/info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["robot_type"] == "haco_bimanual"
    assert (info["total_episodes"], info["total_frames"], info["total_tasks"]) == (2, 8, 1)
    assert (info["chunks_size"], info["data_files_size_in_mb"], info["video_files_size_in_mb"]) == (
        1000,
        100,
        200,
    )
    assert info["fps"] == FPS and info["splits"] == {"train": "0:2"} and info["video_path"] is None
    assert info["data_path"] == "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
    assert info["features"] == features
    assert info["features"]["timestamp"] == {"dtype": "float32", "shape": [1], "names": None}
    for key in ("frame_index", "episode_index", "index", "task_index"):
        assert info["features"][key] == {"dtype": "int64", "shape": [1], "names": None}

    data = pq.read_table(root / "data/chunk-000/file-000.parquet")
    assert data.column_names == list(features)
    schema = data.schema
    assert schema.field("action").type == pa.list_(pa.float32(), 62)
    assert schema.field("observation.state").type == pa.list_(pa.float32(), 130)
    assert schema.field("observation.tactile.wrench").type == pa.list_(
        pa.list_(pa.list_(pa.float32(), 6), 9), 10
    )
    assert schema.field("observation.torque").type == pa.list_(pa.list_(pa.float32(), 44), 9)
    assert schema.field("observation.images.ego").type == pa.struct(
        [("bytes", pa.binary()), ("path", pa.string())]
    )
    assert data.column("observation.images.ego")[0]["bytes"].as_py()[:8] == b"\x89PNG\r\n\x1a\n"
    assert schema.field("timestamp").type == pa.float32()
    for key in ("frame_index", "episode_index", "index", "task_index"):
        assert schema.field(key).type == pa.int64(), key

    eps = pq.read_table(root / "meta/episodes/chunk-000/file-000.parquet")
    base = ["episode_index", "tasks", "length", "data/chunk_index", "data/file_index", "dataset_from_index",
            "dataset_to_index", "meta/episodes/chunk_index", "meta/episodes/file_index"]  # fmt: skip
    stats_cols = [f"stats/{k}/{s}" for k in features for s in hd.STAT_NAMES]
    extra = ["success", "failure", "seed", "data/sha256"]
    assert sorted(eps.column_names) == sorted([*base, *extra, *stats_cols])
    assert eps.schema.field("tasks").type == pa.list_(pa.string())
    assert eps.column("meta/episodes/file_index").to_pylist() == [0, 0]
    assert eps.column("data/file_index").to_pylist() == [0, 1]

    tasks = pq.read_table(root / "meta/tasks.parquet")
    assert tasks.column("task_index").to_pylist() == [0] and tasks.column("task").to_pylist() == [
        TASK
    ]
    assert json.loads(tasks.schema.metadata[b"pandas"])["index_columns"] == [
        "task"
    ]  # pandas index = task

    stats = json.loads((root / "meta/stats.json").read_text())
    assert set(stats) == set(features)
    assert all(
        set(s) == {"min", "max", "mean", "std", "count", "q01", "q10", "q50", "q90", "q99"}
        for s in stats.values()
    )

    if not REFERENCE.is_file():
        return  # the shared reference travels beside the repo, not inside the wheel
    info_tokens = set(_reference_tokens("meta/info.json"))
    for tok in info_tokens - {"dtype", "shape", "names"}:
        assert tok in info or tok in info["features"], tok
    for tok in _reference_tokens("meta/episodes parquet columns"):
        if tok.startswith("stats/"):
            assert all(c in eps.column_names for c in stats_cols)
        else:
            assert tok in eps.column_names, tok


def test_threaded_png_decoding_keeps_order_and_errors():
    rng = np.random.default_rng(0)
    images = [
        rng.integers(0, 256, (8, 8, 3), dtype=np.uint8) for _ in range(3 * codec.MIN_PER_THREAD + 5)
    ]
    blobs = [codec.encode_png(im) for im in images]
    out = codec.decode_pngs(blobs)
    assert len(out) == len(images) and all(
        np.array_equal(a, b) for a, b in zip(out, images, strict=True)
    )
    with pytest.raises(OSError):
        codec.decode_pngs([*blobs[:-1], b"not a png"])
