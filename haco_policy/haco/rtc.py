"""Real-time chunking with training-time prefix conditioning (paper, "Active Compliance
Learning"; Black et al. 2025).

Training: each chunk gets a clean prefix of d ~ U{0..max_prefix} steps: those tokens hold
the ground truth and are conditioned as flow time 1 (the DiT reads the prefix mask), the
rest are noised as usual, and the flow loss counts
only the remaining (postfix) steps that are also inside the episode.

Inference: a policy that executes ``execute`` steps of each chunk and then replans commits
the next ``length`` steps of the old chunk (in a real robot, those run while the new chunk
is computed); the new chunk is sampled with them as its prefix and reproduces them exactly.
"""

from __future__ import annotations

import numpy as np
import torch


def sample_prefix_len(
    batch: int, max_prefix: int, generator: torch.Generator | None = None, device=None
) -> torch.Tensor:
    """Prefix lengths d ~ U{0, ..., max_prefix}, shape (batch,) int64."""
    return torch.randint(0, max_prefix + 1, (batch,), generator=generator, device=device)


def prefix_mask(prefix_len: torch.Tensor, horizon: int) -> torch.Tensor:
    """(B,) lengths -> (B, H) bool, True on the clean prefix steps."""
    steps = torch.arange(horizon, device=prefix_len.device)
    return steps[None, :] < prefix_len[:, None]


def condition_on_prefix(y_t: torch.Tensor, data: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """The noised chunk with its prefix steps replaced by the clean data."""
    return torch.where(mask[..., None], data, y_t)


def loss_weights(mask: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """(B, H) float weights of the flow loss: postfix steps inside the episode."""
    return (~mask & valid).float()


def committed_prefix(chunk: np.ndarray, execute: int, length: int) -> np.ndarray:
    """The steps of ``chunk`` that follow the ``execute`` executed ones: the next prefix."""
    return chunk[execute : execute + length]
