"""All haptic channels of the robot bound to one compiled model, with histories and masks."""

from __future__ import annotations

import mujoco
import numpy as np

from haco_bench.sensing.haptics import Pads, pad_readings
from haco_bench.sensing.history import History
from haco_bench.sensing.noise import WrenchNoise
from haco_bench.sensing.torque import hand_joint_torques
from haco_bench.sim import constants as C
from haco_bench.spaces import DEFAULT_DEFORM_RES, HISTORY


class HapticSuite:
    """Reads wrench (10, 6), deformation (10, R, R) and hand torques (44,) once per control
    step, keeps 9-step histories, and applies per-episode sensor dropout (zeros + mask 0) and,
    given a `WrenchNoise`, wrench sensor noise. ``wrench`` is the true reading (metrics),
    ``sensed_wrench`` what the sensors report (noise, then mask): the observation's rows."""

    def __init__(
        self,
        model: mujoco.MjModel,
        deform_res: int = DEFAULT_DEFORM_RES,
        noise: WrenchNoise | None = None,
    ) -> None:
        self.model = model
        self.noise = noise
        self.res = deform_res
        geoms = np.array([model.geom(g).id for g in C.PAD_GEOMS])
        of_geom = np.full(model.ngeom, -1, dtype=np.int64)
        of_geom[geoms] = np.arange(len(geoms))
        radius = model.geom_size[geoms, 0].copy()
        self.pads = Pads(
            of_geom=of_geom,
            sites=np.array([model.site(s).id for s in C.PAD_SITES]),
            half_length=model.geom_size[geoms, 1] + radius,  # with the capsule's caps
            radius=radius,
        )
        self.hand_act = np.array([model.actuator(f"{j}_servo").id for j in C.HAND_JOINT_NAMES])
        n = len(geoms)
        self.wrench_hist = History(HISTORY, (n, 6))
        self.torque_hist = History(HISTORY, (len(self.hand_act),))
        self.tactile_mask = np.ones(n, dtype=np.float32)
        self.torque_mask = np.ones(len(self.hand_act), dtype=np.float32)
        self.wrench = np.zeros((n, 6))
        self.sensed_wrench = np.zeros((n, 6))
        self.deform = np.zeros((n, deform_res, deform_res), dtype=np.float32)

    def reset(
        self,
        data: mujoco.MjData,
        rng: np.random.Generator,
        dropout: float,
        noise_key: tuple[int, int] = (0, 0),
    ) -> None:
        """New episode: draw dropped sensors (probability `dropout` each, from `rng`), restart
        the wrench noise from `noise_key` (its own generator), fill histories."""
        if dropout > 0:
            self.tactile_mask = (rng.random(len(self.tactile_mask)) >= dropout).astype(np.float32)
            self.torque_mask = (rng.random(len(self.torque_mask)) >= dropout).astype(np.float32)
        else:
            self.tactile_mask[:] = 1.0
            self.torque_mask[:] = 1.0
        if self.noise is not None:
            self.noise.reset(noise_key)
        self._read(data)
        self.wrench_hist.fill(self.sensed_wrench)
        self.torque_hist.fill(self._masked_torque())

    def update(self, data: mujoco.MjData) -> None:
        self._read(data)
        self.wrench_hist.push(self.sensed_wrench)
        self.torque_hist.push(self._masked_torque())

    def _read(self, data: mujoco.MjData) -> None:
        self.wrench, self.sensed_wrench, self.deform = pad_readings(
            self.model, data, self.pads, self.res, self.tactile_mask
        )
        if self.noise is not None:
            self.sensed_wrench = self.noise.apply(self.wrench) * self.tactile_mask[:, None]
        self.torque = hand_joint_torques(data, self.hand_act)

    def _masked_torque(self) -> np.ndarray:
        return self.torque * self.torque_mask

    def fingertip_force(self) -> np.ndarray:
        """(10,) contact force magnitude N per pad (true value, for metrics; not masked)."""
        f = self.wrench[:, :3]
        return np.sqrt(np.add.reduce(f * f, axis=1))  # np.linalg.norm's own sum, unwrapped
