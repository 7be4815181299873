"""`HacoConfig`: the sizes of the HACo network and one flag per ablation of paper Table II.

A frozen, keyword-only dataclass; variants come from ``dataclasses.replace`` or
``HacoConfig.from_dict(overrides)``. ``to_dict``/``from_dict`` round-trip through JSON
(``config.json`` of a checkpoint); an unknown key is an error, not silently dropped.

The ablation flags (``ABLATIONS`` maps each Table II row to its flag):

* haptic perception: ``no_haptics`` (no haptic encoder, no CGM), ``tactile_only``
  (w/o torque feedback), ``torque_only`` (w/o tactile feedback), ``no_coupled_encoding``
  (tactile tokens per pad and one torque token per hand, not fused per digit);
* compliance learning: ``no_cis`` (compliant action target, no Δq_ci channels),
  ``nominal_no_cis`` (``action.nominal`` target, no Δq_ci: the cumulative row);
* compliance grounding: ``visuo_haptic_fusion`` (haptic tokens join the vision/state
  context instead of CGM), ``action_suffix_fusion`` (haptic tokens appended to the action
  token sequence), ``cgm_no_gate`` (CGM residual without the tanh gate);
* vision: ``no_wrist_cameras`` (ego view only).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from haco_bench import spaces

INTENT_DIM = len(spaces.HAND_JOINT_NAMES)  # Δq_ci over both hands' joints (44)
N_DIGITS = spaces.N_PADS  # 10 haptic tokens

# Paper Table II row -> HacoConfig flag.
ABLATIONS = {
    "w/o Haptic Feedback": "no_haptics",
    "w/o Tactile Feedback": "torque_only",
    "w/o Torque Feedback": "tactile_only",
    "w/o Coupled Encoding": "no_coupled_encoding",
    "w/o Compliant-Intent Supervision": "no_cis",
    "Nominal Action, w/o CIS": "nominal_no_cis",
    "Visuo-Haptic Fusion": "visuo_haptic_fusion",
    "Action-Suffix Fusion": "action_suffix_fusion",
    "CGM w/o Gate": "cgm_no_gate",
    "w/o Wrist Cameras": "no_wrist_cameras",
}
_HAPTIC_FLAGS = ("tactile_only", "torque_only", "no_coupled_encoding", "visuo_haptic_fusion")
_HAPTIC_FLAGS += ("action_suffix_fusion", "cgm_no_gate")
_FUSION_FLAGS = ("visuo_haptic_fusion", "action_suffix_fusion", "cgm_no_gate")


@dataclass(frozen=True, kw_only=True)
class HacoConfig:
    """Network sizes, flow/RTC settings and ablation flags of a HACo policy."""

    # chunking and flow matching (paper: "Active Compliance Learning", "Experimental Setup")
    horizon: int = 40  # H action steps per chunk
    flow_steps: int = 5  # Euler steps at inference
    # std of the source noise Y_0 at inference (1: as trained; < 1 samples nearer the
    # flow's mode, a sampling temperature; 0: deterministic given the observation)
    noise_scale: float = 1.0
    cis_weight: float = 0.5  # λ_CIS
    rtc_max_prefix: int = 12  # training prefix d ~ U{0..12}
    # training only: the share of training samples whose haptic encoder inputs are all
    # masked, as a missing sensor's are, so the network learns to act without them too
    # (a contact memory, when on, still reads the wrench)
    haptic_dropout: float = 0.0
    rtc_prefix: int = 10  # inference prefix committed from the previous chunk
    execute_steps: int = 10  # steps of each chunk executed before replanning (see policy.py)
    # action representation: False learns the EE position targets in the world frame; True
    # learns them as offsets from the EE position observed at the chunk's start (the other
    # channels stay absolute), so a motion's shape does not depend on where the object is
    relative_arm: bool = False
    # action expert (DiT)
    d_model: int = 128
    n_layers: int = 4  # blocks alternate cross-attention (even) and self-attention (odd)
    n_heads: int = 4
    mlp_ratio: int = 4
    # vision and language
    cameras: tuple[str, ...] = spaces.CAMERAS
    image_size: int = 64  # views are area-resized to this (from 128) before the CNN
    cnn_channels: tuple[int, ...] = (32, 64, 128)  # stride-2 convs; a last one to d_model
    vocab_buckets: int = 1024  # hashed word vocabulary of the instruction embedding
    instructions: tuple[str, ...] = ()  # the training tasks; the first is the default
    # haptics (paper: "Kinematics-Aligned Haptic Perception")
    d_haptic: int = 64
    haptic_layers: int = 2  # cross-digit transformer depth
    history: int = 9  # L
    # memory: the EE positions observed memory_stride, 2·memory_stride, … steps back
    # (memory_steps of them; the episode's first frame where it is shorter), as offsets
    # from the current ones, projected (zero-initialised) into the state token; 0: none
    memory_steps: int = 0
    memory_stride: int = 8
    # contact memory (haco_policy.haco.contact): per hand, its current contact's height and
    # pad forces against its earlier contacts', through the same projection; off: none
    contact_memory: bool = False
    deform_size: int = 16  # R of the deformation maps
    # ablations (paper Table II); see the module docstring
    no_haptics: bool = False
    tactile_only: bool = False
    torque_only: bool = False
    no_coupled_encoding: bool = False
    no_cis: bool = False
    nominal_no_cis: bool = False
    visuo_haptic_fusion: bool = False
    action_suffix_fusion: bool = False
    cgm_no_gate: bool = False
    no_wrist_cameras: bool = False

    def __post_init__(self) -> None:
        object.__setattr__(self, "cameras", tuple(self.cameras))
        object.__setattr__(self, "cnn_channels", tuple(int(c) for c in self.cnn_channels))
        object.__setattr__(self, "instructions", tuple(str(s) for s in self.instructions))
        for name in ("horizon", "flow_steps", "d_model", "n_layers", "n_heads", "mlp_ratio"):
            _positive(name, getattr(self, name))
        for name in ("image_size", "vocab_buckets", "d_haptic", "haptic_layers", "history"):
            _positive(name, getattr(self, name))
        _positive("deform_size", self.deform_size)
        _positive("execute_steps", self.execute_steps)
        _positive("memory_stride", self.memory_stride)
        if (
            isinstance(self.memory_steps, bool)
            or not isinstance(self.memory_steps, int)
            or self.memory_steps < 0
        ):
            raise ValueError(f"memory_steps must be an int >= 0, got {self.memory_steps!r}")
        scale = self.noise_scale
        if isinstance(scale, bool) or not isinstance(scale, int | float) or not 0 <= scale <= 10:
            raise ValueError(f"noise_scale must be a number in [0, 10], got {scale!r}")
        object.__setattr__(self, "noise_scale", float(scale))
        share = self.haptic_dropout
        if isinstance(share, bool) or not isinstance(share, int | float) or not 0 <= share <= 1:
            raise ValueError(f"haptic_dropout must be a number in [0, 1], got {share!r}")
        object.__setattr__(self, "haptic_dropout", float(share))
        if self.d_model % self.n_heads or self.d_haptic % self.n_heads:
            raise ValueError(
                f"d_model ({self.d_model}) and d_haptic ({self.d_haptic}) must be multiples of n_heads ({self.n_heads})"
            )
        if not 0 <= self.rtc_max_prefix < self.horizon:
            raise ValueError(
                f"rtc_max_prefix must be in [0, horizon={self.horizon}), got {self.rtc_max_prefix}"
            )
        if not 0 <= self.rtc_prefix <= self.rtc_max_prefix:
            raise ValueError(
                f"rtc_prefix must be in [0, rtc_max_prefix={self.rtc_max_prefix}] (what training saw), got {self.rtc_prefix}"
            )
        if self.execute_steps + self.rtc_prefix > self.horizon:
            raise ValueError(
                f"execute_steps + rtc_prefix must be <= horizon={self.horizon}, got {self.execute_steps} + {self.rtc_prefix}"
            )
        unknown = [c for c in self.cameras if c not in spaces.CAMERAS]
        if unknown or len(set(self.cameras)) != len(self.cameras):
            raise ValueError(
                f"cameras must be distinct names from {list(spaces.CAMERAS)}, got {list(self.cameras)}"
            )
        if self.cis_weight < 0:
            raise ValueError(f"cis_weight must be >= 0, got {self.cis_weight}")
        if self.tactile_only and self.torque_only:
            raise ValueError("tactile_only and torque_only exclude each other (that is no_haptics)")
        fusion = [f for f in _FUSION_FLAGS if getattr(self, f)]
        if len(fusion) > 1:
            raise ValueError(f"at most one compliance-grounding ablation at a time, got {fusion}")
        if self.no_haptics:
            clash = [f for f in _HAPTIC_FLAGS if getattr(self, f)]
            if clash:
                raise ValueError(f"no_haptics leaves nothing for {clash} to change; drop them")

    # ------------------------------------------------------------------ derived settings
    @property
    def policy(self) -> str:
        """The checkpoint's ``"policy"`` (``haco_bench.policies.CHECKPOINT_LOADERS``)."""
        return "haco"

    @property
    def use_tactile(self) -> bool:
        return not (self.no_haptics or self.torque_only)

    @property
    def use_torque(self) -> bool:
        return not (self.no_haptics or self.tactile_only)

    @property
    def use_haptics(self) -> bool:
        return not self.no_haptics

    @property
    def use_cgm(self) -> bool:
        return self.use_haptics and not (self.visuo_haptic_fusion or self.action_suffix_fusion)

    @property
    def use_cis(self) -> bool:
        return not (self.no_cis or self.nominal_no_cis)

    @property
    def target_key(self) -> str:
        """Dataset feature the action channels learn: compliant or nominal commands."""
        return "action.nominal" if self.nominal_no_cis else "action"

    @property
    def y_dim(self) -> int:
        """Channels of the flow target Y = [A (62); Δq_ci (44)] (62 without CIS)."""
        return spaces.ACTION_DIM + (INTENT_DIM if self.use_cis else 0)

    @property
    def views(self) -> tuple[str, ...]:
        """Cameras the vision encoder reads (wrist views dropped by no_wrist_cameras)."""
        if self.no_wrist_cameras:
            return tuple(c for c in self.cameras if not c.endswith("_wrist"))
        return self.cameras

    # ------------------------------------------------------------------------------ JSON
    def to_dict(self) -> dict[str, Any]:
        out = dataclasses.asdict(self)
        return {k: list(v) if isinstance(v, tuple) else v for k, v in out.items()}

    @classmethod
    def from_dict(cls, data: dict[str, Any], base: HacoConfig | None = None) -> HacoConfig:
        """A config from a (possibly partial) dict of overrides on ``base`` (default config)."""
        if not isinstance(data, dict):
            raise TypeError(f"HacoConfig.from_dict needs a dict, got {type(data).__name__}")
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown HacoConfig keys {unknown}; known keys: {sorted(known)}")
        return dataclasses.replace(base or cls(), **data)


def _positive(name: str, value: int) -> None:
    if not isinstance(value, int) or isinstance(value, bool) or value <= 0:
        raise ValueError(f"{name} must be a positive integer, got {value!r}")
