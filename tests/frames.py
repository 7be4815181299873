"""A recorded dataset frame as the env observation it was recorded from (policy tests)."""

from __future__ import annotations

import numpy as np

from haco_bench.data import recorded_observation


def frame_obs(dataset, i: int) -> dict[str, np.ndarray]:
    """Frame ``i`` of ``dataset`` as the env's observation dict (``observation.images.ego``
    -> ``images/ego``; the next state is not an observation)."""
    return recorded_observation(dataset.frame(i))
