"""Conditional flow matching helpers (stateless; paper, "Active Compliance Learning", eq. flow_path).

Time convention: flow time t in [0, 1], **t = 0 is noise, t = 1 is data**:

    Y_t = (1 - t) · Y_0 + t · Y_1,   Y_0 ~ N(0, I) (noise),  Y_1 = data
    v*  = Y_1 - Y_0                  (the constant velocity of the straight path)

Training draws t ~ U[0, 1) per sample and regresses v_θ(Y_t, t) on v*. Sampling
integrates dY/dt = v_θ from t = 0 to 1 with ``steps`` explicit Euler steps
(t_k = k / steps). ``HacoModel.sample`` starts it from σ·Y_0, σ = ``HacoConfig.noise_scale``:
1 (the default) is the distribution trained on, σ < 1 a sampling temperature that keeps
chunks nearer the mode. With an RTC prefix, the prefix tokens are held at their clean values
(flow time 1, which the velocity model is told through its prefix mask) while the rest
move with the sampler.
All noise comes from a caller's ``torch.Generator``, so results are reproducible.
"""

from __future__ import annotations

from collections.abc import Callable

import torch

Velocity = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]


def sample_time(batch: int, generator: torch.Generator | None = None, device=None) -> torch.Tensor:
    """Flow times t ~ U[0, 1), shape (batch,)."""
    return torch.rand(batch, generator=generator, device=device)


def sample_noise(shape, generator: torch.Generator | None = None, device=None) -> torch.Tensor:
    """Source samples Y_0 ~ N(0, I)."""
    return torch.randn(shape, generator=generator, device=device)


def interpolate(noise: torch.Tensor, data: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """Y_t = (1 - t) noise + t data; t broadcasts from the left ((B,) or (B, H))."""
    t = t.reshape(*t.shape, *([1] * (data.dim() - t.dim())))
    return (1 - t) * noise + t * data


def target_velocity(noise: torch.Tensor, data: torch.Tensor) -> torch.Tensor:
    """v* = data - noise."""
    return data - noise


def euler_sample(
    velocity: Velocity,
    noise: torch.Tensor,
    steps: int,
    prefix: torch.Tensor | None = None,
    prefix_mask: torch.Tensor | None = None,
) -> torch.Tensor:
    """Integrate from ``noise`` (t = 0) to data (t = 1) in ``steps`` Euler steps.

    ``velocity(y, t)`` takes y (B, H, C) and the flow time t (B,). With ``prefix``
    (B, H, C) and ``prefix_mask`` (B, H) bool, masked tokens are held at the prefix values
    throughout and returned unchanged (inpainting by conditioning).
    """
    if steps <= 0:
        raise ValueError(f"steps must be positive, got {steps}")
    y = noise
    keep = None
    if prefix is not None and prefix_mask is not None:
        keep = prefix_mask[..., None]
        y = torch.where(keep, prefix, y)
    dt = 1.0 / steps
    for k in range(steps):
        t = torch.full(noise.shape[:1], k * dt, device=noise.device)
        y = y + dt * velocity(y, t)
        if keep is not None:
            y = torch.where(keep, prefix, y)
    return y
