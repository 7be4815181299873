"""LeRobot's own reader loads a collected dataset (runs only where lerobot is importable).

LeRobot 0.4.4 is the newest release for Python 3.11 and installs its own torch build, so
it is not a dependency of this project; install it in a separate venv with this project
to run this test (see ../shared/reference/lerobot-v3-format.md).
"""

from __future__ import annotations

import numpy as np
import pytest

lerobot_dataset = pytest.importorskip("lerobot.datasets.lerobot_dataset")

from haco_bench.collect import collect  # noqa: E402
from haco_bench.data import load_dataset  # noqa: E402


def test_lerobot_reads_a_collected_dataset(tmp_path):
    root = tmp_path / "ds"
    collect("unscrew_cap", 1, root, keep_failures=True, image_size=32, max_steps=8, progress=False)
    ours = load_dataset(root)
    theirs = lerobot_dataset.LeRobotDataset("local/haco_unscrew_cap", root=root)
    assert len(theirs) == len(ours) == 8
    item = theirs[3]
    np.testing.assert_allclose(item["action"].numpy(), ours.frame(3)["action"])
    assert tuple(item["observation.tactile.wrench"].shape) == (10, 9, 6)
    assert tuple(item["observation.images.ego"].shape) == (3, 32, 32)
