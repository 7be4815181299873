"""Evaluation artifacts: an mp4 per video episode and a force/torque PNG per episode.

Video frames are the env's three-view mosaic (ego, left wrist, right wrist) above a
fingertip-force strip: one trace per pad over the episode's time axis with the task's
safe-force line; the caption shows the task, seed and time, and the outcome (the failure
reason in red) is burned into the last second of the clip. Files are written to a
temporary name and renamed, so a crash never leaves a truncated mp4 or PNG behind.
"""

from __future__ import annotations

import io
import os
from pathlib import Path

import numpy as np

from haco_bench.data.layout import atomic_write_bytes

# left hand in blues, right hand in reds: thumb..pinky from dark to light
PAD_COLOURS = [
    (31, 119, 180), (66, 146, 198), (107, 174, 214), (158, 202, 225), (198, 219, 239),
    (203, 24, 29), (239, 59, 44), (251, 106, 74), (252, 146, 114), (252, 187, 161),
]  # fmt: skip
PAD_LABELS = [f"{h} {d}" for h in ("L", "R") for d in ("thumb", "index", "middle", "ring", "pinky")]
STRIP_H = 96


def _font(size: int):
    from PIL import ImageFont

    try:
        return ImageFont.load_default(size=size)
    except TypeError:  # Pillow < 10.1
        return ImageFont.load_default()


class VideoWriter:
    """Streams composed frames into an H.264 mp4 (PyAV), renamed into place on close."""

    def __init__(self, path: str | Path, *, width: int, height: int, fps: int) -> None:
        import av

        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}.tmp")
        self.container = av.open(str(self.tmp), mode="w", format="mp4")
        codec = "libx264" if "libx264" in av.codecs_available else "mpeg4"
        self.stream = self.container.add_stream(codec, rate=fps)
        self.stream.width, self.stream.height, self.stream.pix_fmt = width, height, "yuv420p"
        if codec == "libx264":
            self.stream.options = {"crf": "23", "preset": "veryfast"}

    def write(self, frame: np.ndarray) -> None:
        import av

        for packet in self.stream.encode(av.VideoFrame.from_ndarray(frame, format="rgb24")):
            self.container.mux(packet)

    def close(self) -> Path:
        for packet in self.stream.encode():
            self.container.mux(packet)
        self.container.close()
        os.replace(self.tmp, self.path)
        return self.path

    def abort(self) -> None:
        try:
            self.container.close()
        finally:
            self.tmp.unlink(missing_ok=True)


class EpisodeVideo:
    """Composes mosaic + force strip + captions per step and streams them to an mp4."""

    def __init__(
        self,
        path: str | Path,
        *,
        title: str,
        max_steps: int,
        dt: float,
        safe_force_n: float,
        fps: int,
    ) -> None:
        self.path, self.title, self.max_steps, self.dt = Path(path), title, max_steps, dt
        self.safe, self.fps = safe_force_n, fps
        self.f_max = max(2.5 * safe_force_n, 10.0)
        self.writer: VideoWriter | None = None
        self.strip = None
        self.last_xy: list[tuple[float, float]] | None = None

    def _new_strip(self, width: int):
        from PIL import Image, ImageDraw

        strip = Image.new("RGB", (width, STRIP_H), (250, 250, 250))
        draw = ImageDraw.Draw(strip)
        y = self._y(self.safe)
        for x in range(0, width, 8):  # dashed safe-force line
            draw.line([(x, y), (x + 4, y)], fill=(90, 90, 90))
        draw.text((4, max(0, y - 13)), f"safe {self.safe:g} N", fill=(90, 90, 90), font=_font(10))
        draw.text((4, 2), f"fingertip force (0-{self.f_max:g} N)", fill=(0, 0, 0), font=_font(10))
        return strip

    def _y(self, f: float) -> float:
        return (STRIP_H - 2) - (STRIP_H - 14) * min(max(f, 0.0), self.f_max) / self.f_max

    def add(self, step: int, mosaic: np.ndarray | None, forces: np.ndarray) -> None:
        """Record step ``step``'s forces, and a video frame when ``mosaic`` is given."""
        from PIL import ImageDraw

        if self.strip is None:
            if mosaic is None:
                return
            self.strip = self._new_strip(mosaic.shape[1])
        w = self.strip.width
        xy = [(w * step / self.max_steps, self._y(float(f))) for f in forces]
        if self.last_xy is not None:
            draw = ImageDraw.Draw(self.strip)
            for k, (a, b) in enumerate(zip(self.last_xy, xy, strict=True)):
                draw.line([a, b], fill=PAD_COLOURS[k], width=1)
        self.last_xy = xy
        if mosaic is not None:
            self._emit(step, mosaic, None)

    def _emit(self, step: int, mosaic: np.ndarray, banner: tuple[str, tuple] | None) -> None:
        from PIL import Image, ImageDraw

        h, w = mosaic.shape[:2]
        canvas = Image.new("RGB", (w, h + STRIP_H))
        canvas.paste(Image.fromarray(mosaic), (0, 0))
        canvas.paste(self.strip, (0, h))
        draw = ImageDraw.Draw(canvas)
        caption = f"{self.title}   t = {step * self.dt:5.2f} s"
        draw.rectangle([0, 0, w, 16], fill=(0, 0, 0))
        draw.text((4, 2), caption, fill=(255, 255, 255), font=_font(12))
        if banner is not None:
            text, colour = banner
            draw.rectangle([0, h // 2 - 16, w, h // 2 + 16], fill=colour)
            draw.text((8, h // 2 - 9), text, fill=(255, 255, 255), font=_font(16))
        frame = np.asarray(canvas)
        if self.writer is None:
            self.writer = VideoWriter(self.path, width=w, height=h + STRIP_H, fps=self.fps)
        self.writer.write(frame)

    def finish(self, step: int, mosaic: np.ndarray, outcome: str, failed: bool) -> Path | None:
        """Burn the outcome into one second of final frames and close the file."""
        if self.strip is None:
            self.strip = self._new_strip(mosaic.shape[1])
        colour = (200, 30, 30) if failed else (30, 140, 60)
        for _ in range(self.fps):
            self._emit(step, mosaic, (outcome, colour))
        return self.writer.close() if self.writer else None

    def abort(self) -> None:
        if self.writer is not None:
            self.writer.abort()


def plot_episode(
    path: str | Path,
    *,
    title: str,
    dt: float,
    forces: np.ndarray,
    torques: np.ndarray,
    safe_force_n: float,
    failure_step: int | None,
) -> Path:
    """PNG of fingertip forces (10 pads, with the safe-force line) and hand joint torques
    (44) over time; a vertical line marks the failure step."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    t = np.arange(1, len(forces) + 1) * dt
    fig, (ax_f, ax_t) = plt.subplots(2, 1, figsize=(9, 6), sharex=True, constrained_layout=True)
    for k in range(forces.shape[1] if forces.ndim == 2 else 0):
        ax_f.plot(t, forces[:, k], color=np.array(PAD_COLOURS[k]) / 255, lw=1, label=PAD_LABELS[k])
    ax_f.axhline(safe_force_n, color="k", ls="--", lw=1, label=f"safe {safe_force_n:g} N")
    ax_f.set_ylabel("fingertip force (N)")
    ax_f.legend(ncol=6, fontsize=7, loc="upper left")
    ax_f.set_title(title)
    n = torques.shape[1] if torques.ndim == 2 else 0
    for j in range(n):
        ax_t.plot(
            t, torques[:, j], color="tab:blue" if j < n // 2 else "tab:red", lw=0.5, alpha=0.6
        )
    ax_t.set_ylabel("hand joint torque (N·m)\nleft blue, right red")
    ax_t.set_xlabel("time (s)")
    if failure_step is not None:
        for ax in (ax_f, ax_t):
            ax.axvline(failure_step * dt, color="r", lw=1)
    png = io.BytesIO()
    fig.savefig(png, format="png", dpi=100)
    plt.close(fig)
    atomic_write_bytes(path, png.getvalue())
    return path
