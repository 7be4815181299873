"""LeRobot's own ACT and Diffusion Policy, trained by ``lerobot-train`` on a collected dataset
(tools/lerobot_train.sh) and served by tools/lerobot_server.py, score through
``evaluate(policy="ws://...")``.

Runs only where ``make lerobot-venv`` built .venv-lerobot (LeRobot 0.4.4 and its own torch);
slow: each policy trains 2 steps at toy sizes, which with LeRobot's imports takes about a
minute per policy on 2 cores.
"""

from __future__ import annotations

import json
import os
import queue
import re
import subprocess
import threading
from pathlib import Path

import numpy as np
import pytest

from haco_bench.collect import collect
from haco_bench.data import load_dataset, recorded_observation
from haco_bench.eval import evaluate
from haco_bench.policies import PolicyLoadError, load_policy, policy_checksum
from haco_bench.registration import make_env, resolve_task

ROOT = Path(__file__).resolve().parents[1]
LEROBOT_BIN = ROOT / ".venv-lerobot" / "bin"

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(
        not (LEROBOT_BIN / "lerobot-train").exists(),
        reason="no .venv-lerobot (make lerobot-venv)",
    ),
]

TASK = "UnscrewCap-v0"
IMAGE = 64
# Toy sizes: the test checks the plumbing, not the policies (docs/lerobot.md has the real ones).
TINY = {
    "act": [
        "--policy.dim_model=64", "--policy.n_heads=4", "--policy.dim_feedforward=128",
        "--policy.n_encoder_layers=1", "--policy.n_vae_encoder_layers=1",
        "--policy.chunk_size=10", "--policy.n_action_steps=5",
    ],
    "diffusion": [
        "--policy.down_dims=[32, 64]", "--policy.horizon=8", "--policy.n_action_steps=4",
        "--policy.drop_n_last_frames=3", "--policy.diffusion_step_embed_dim=32",
        "--policy.spatial_softmax_num_keypoints=8", "--policy.num_inference_steps=2",
    ],
}  # fmt: skip
ENV = {**os.environ, "OMP_NUM_THREADS": "1"}

# LeRobot's own path, in its venv: its dataset item for a frame, its processors, its policy.
REFERENCE = """
import json, random, sys
import numpy as np, torch
from lerobot.configs.policies import PreTrainedConfig
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from lerobot.policies.factory import get_policy_class, make_pre_post_processors
ckpt, root, index, seed = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
torch.set_num_threads(1)
cfg = PreTrainedConfig.from_pretrained(ckpt)
cfg.device = "cpu"
policy = get_policy_class(cfg.type).from_pretrained(ckpt, config=cfg).eval()
pre, post = make_pre_post_processors(cfg, pretrained_path=ckpt)
item = LeRobotDataset("local/haco_bench", root=root)[index]
used = ["observation.state", *cfg.image_features]
batch = {k: item[k].unsqueeze(0) for k in used}
random.seed(seed); np.random.seed(seed); torch.manual_seed(seed)
policy.reset()
with torch.inference_mode():
    action = post(policy.select_action(pre(batch)))
print(json.dumps(action.reshape(-1).tolist()))
"""


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("lerobot") / "data"
    collect(TASK, 2, root, image_size=IMAGE, max_steps=30, keep_failures=True, progress=False)
    return root


@pytest.fixture(scope="module", params=["act", "diffusion"])
def trained(request, dataset, tmp_path_factory):
    """(kind, lerobot-train output directory) after 2 training steps."""
    kind = request.param
    out = tmp_path_factory.mktemp(f"lerobot_{kind}") / "run"
    cmd = ["bash", str(ROOT / "tools" / "lerobot_train.sh"), kind, str(dataset), str(out),
           "--steps=2", "--batch_size=2", "--save_freq=2", "--log_freq=1", *TINY[kind]]  # fmt: skip
    done = subprocess.run(cmd, capture_output=True, text=True, env=ENV, timeout=600)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-3000:]
    assert "step:2 " in done.stdout + done.stderr  # lerobot-train logged its second update
    return kind, out


@pytest.fixture(scope="module")
def served(trained):
    """(kind, checkpoint dir, url) of tools/lerobot_server.py serving the trained policy."""
    kind, out = trained
    cmd = [str(LEROBOT_BIN / "python"), str(ROOT / "tools" / "lerobot_server.py"), str(out),
           "--port", "0"]  # fmt: skip
    proc = subprocess.Popen(cmd, stderr=subprocess.PIPE, text=True, env=ENV)
    lines: queue.Queue[str] = queue.Queue()
    threading.Thread(target=lambda: [lines.put(x) for x in proc.stderr], daemon=True).start()
    try:
        url, seen = None, []
        while url is None:
            line = lines.get(timeout=180)
            seen.append(line)
            found = re.search(r"serving \S+ on (ws://127\.0\.0\.1:\d+)", line)
            url = found.group(1) if found else None
            assert proc.poll() is None, "".join(seen)
        yield kind, out / "checkpoints" / "last" / "pretrained_model", url
    finally:
        proc.terminate()
        proc.wait(timeout=30)


def test_a_served_lerobot_policy_is_evaluated_and_recorded(served, tmp_path):
    kind, checkpoint, url = served
    out = tmp_path / "result.json"
    result = evaluate(url, TASK, episodes=1, workers=1, image_size=IMAGE, max_steps=12,
                      out=out, progress=False)  # fmt: skip
    (task,) = result["tasks"].values()
    (row,) = task["episodes"]
    assert row["failure"] != "policy_error" and row["error"] is None, row
    assert row["steps"] == 12 or row["success"], row  # it acted until the cap (or succeeded)
    served_meta = result["provenance"]["policy_server"]
    assert served_meta["name"] == f"lerobot-{kind}" and served_meta["policy_type"] == kind
    # The server hashes the checkpoint the way haco-bench hashes its own checkpoint dirs.
    assert served_meta["checksum"] == policy_checksum(str(checkpoint))
    assert json.loads(out.read_text())["tasks"] == result["tasks"]


def test_the_served_action_is_lerobots_own_on_a_dataset_frame(served, dataset):
    """The env observation, sent through the protocol and the adapter, gives the action
    LeRobot computes from its own dataset item of the same frame (same seed)."""
    kind, checkpoint, url = served
    index, seed = 7, 123
    frame = load_dataset(dataset).frame(index)
    obs = recorded_observation(frame)
    env = make_env(resolve_task(TASK), image_size=IMAGE)
    try:
        policy = load_policy(url, env=env, seed=seed)
        policy.reset()
        action = policy.act(obs)
    finally:
        env.close()
    ref = subprocess.run(
        [
            str(LEROBOT_BIN / "python"),
            "-c",
            REFERENCE,
            str(checkpoint),
            str(dataset),
            str(index),
            str(seed),
        ],  # fmt: skip
        capture_output=True,
        text=True,
        env={**ENV, "HF_HUB_OFFLINE": "1"},
        timeout=300,
    )
    assert ref.returncode == 0, ref.stderr[-3000:]
    expected = np.array(json.loads(ref.stdout.strip().splitlines()[-1]), dtype=np.float32)
    assert action.dtype == np.float32 and action.shape == (62,)
    np.testing.assert_allclose(action, expected, rtol=0, atol=1e-5)


def test_the_server_refuses_an_env_with_another_image_size(served):
    _, _, url = served
    env = make_env(resolve_task(TASK), image_size=IMAGE // 2)
    try:
        with pytest.raises(PolicyLoadError, match="images/"):
            load_policy(url, env=env, seed=0)
    finally:
        env.close()
