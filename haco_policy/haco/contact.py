"""Contact memory: how a hand's current contact compares with its earlier ones.

Some decisions turn on a change between two contacts that lie a whole regrasp cycle
apart, far beyond the 9-step sensor histories. In UnscrewCap the threaded cap rises
about 0.7 mm per sweep, then drops about 4 mm onto the neck when the thread runs out;
the loose cap then sits where it sat at the start, so one press of it looks much like
an early press of the threaded cap. What differs is the comparison with the press just
before: the hand sits lower (when its targets follow the cap, as the expert's do), or
the index pad goes slack while the middle pad bears down (when they do not, as a
policy's, planned before the touch, do not).

``ContactMemory`` reads each step's observation and, per hand, splits the steps into
*contact segments*: the summed force of the hand's five pads above ``CONTACT_N``, with
dips of up to ``GAP_STEPS`` steps bridged. It keeps the means of every segment of
``MIN_STEPS`` or more (shorter ones are grazes) and reports per hand (left, right),
``HAND_DIM`` numbers:

- ``(peak - now) / SCALE_M`` and ``(previous - now) / SCALE_M``: the highest earlier
  segment's mean EE height and the previous segment's, minus the running mean of the
  current (or last) segment;
- ``1`` once an earlier segment exists (the differences are 0 until then);
- the running mean force of each of the hand's 5 pads over the current (or last)
  segment, then over the previous segment (0 until one exists), over ``FORCE_N``;

clipped to ±``CLIP``. Only the observation is read (the state's EE heights and the
newest wrench sample of each pad, masked as observed), so a policy's rollout and the
training windows give the same numbers: both run this class over an episode's steps in
order.
"""

from __future__ import annotations

import numpy as np

from haco_bench import spaces
from haco_bench.spaces import EE_POS_STATE
from haco_policy.haco.inputs import CONTACT_DIM

CONTACT_N = 2.0  # summed pad force of a hand in contact, N
GAP_STEPS = 3  # a segment survives force dips this long
MIN_STEPS = 5  # shorter segments (grazes) are not remembered
SCALE_M = 0.005  # height differences are given in units of 5 mm
FORCE_N = 2.5  # pad forces in units of 2.5 N
CLIP = 4.0
PADS = len(spaces.DIGITS)  # per hand, spaces.PAD_NAMES order: left thumb..pinky, right thumb..pinky
HAND_DIM = 3 + 2 * PADS
EE_Z_STATE = EE_POS_STATE[[2, 5]]  # left, right EE height inside the state
assert CONTACT_DIM == 2 * HAND_DIM


class _Hand:
    def __init__(self) -> None:
        self.since = GAP_STEPS + 1  # steps since the last contact step
        self.count = 0  # steps, height sum and pad force sums of the current segment
        self.height = 0.0
        self.force = np.zeros(PADS)
        self.peak = -np.inf
        self.previous: tuple[float, np.ndarray] | None = None  # (height, pad forces)
        self.out = np.zeros(HAND_DIM)

    def step(self, z: float, force: np.ndarray) -> np.ndarray:
        if force.sum() <= CONTACT_N:
            self.since += 1
            return self.out
        if self.since > GAP_STEPS:  # a new segment: remember the one before
            if self.count >= MIN_STEPS:
                self.previous = (self.height / self.count, self.force / self.count)
                self.peak = max(self.peak, self.previous[0])
            self.count, self.height, self.force = 0, 0.0, np.zeros(PADS)
        self.count += 1
        self.height += z
        self.force = self.force + force
        self.since = 0
        now = self.height / self.count
        out = np.zeros(HAND_DIM)
        out[3 : 3 + PADS] = self.force / self.count / FORCE_N
        if self.previous is not None:
            out[:3] = (self.peak - now) / SCALE_M, (self.previous[0] - now) / SCALE_M, 1.0
            out[3 + PADS :] = self.previous[1] / FORCE_N
        self.out = np.clip(out, -CLIP, CLIP)
        return self.out


class ContactMemory:
    """``step(state, wrench) -> (CONTACT_DIM,) float32`` once per step, in order, from
    ``reset()`` (a new object is reset)."""

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self._hands = (_Hand(), _Hand())

    def step(self, state: np.ndarray, wrench: np.ndarray) -> np.ndarray:
        """``state`` (130,) and ``wrench`` (10, L, 6) of one observation, unnormalised."""
        z = np.asarray(state, np.float64)[EE_Z_STATE]
        force = np.linalg.norm(np.asarray(wrench, np.float64)[:, -1, :3], axis=-1)
        out = [
            h.step(float(z[k]), force[k * PADS : (k + 1) * PADS]) for k, h in enumerate(self._hands)
        ]
        return np.concatenate(out).astype(np.float32)


def contact_features(states: np.ndarray, wrenches: np.ndarray) -> np.ndarray:
    """(T, CONTACT_DIM) float32 for one episode's observations in order: ``states`` (T, 130),
    ``wrenches`` (T, 10, L, 6)."""
    memory = ContactMemory()
    rows = [memory.step(s, w) for s, w in zip(states, wrenches, strict=True)]
    return np.stack(rows) if rows else np.zeros((0, CONTACT_DIM), np.float32)
