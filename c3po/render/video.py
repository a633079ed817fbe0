"""Frames to files: a grid of labelled frames, and videos (mp4 through imageio or an ffmpeg binary, else an
animated GIF, with a warning), each written to a temporary name and renamed."""

from __future__ import annotations

import os
import shutil
import subprocess
import warnings
from typing import TYPE_CHECKING, Callable, Sequence

import numpy as np

from chronogem.files import atomic_write

if TYPE_CHECKING:  # mujoco is imported where it is used: importing c3po must not load a renderer
    pass



def tile(frames: Sequence[np.ndarray], columns: int, labels: Sequence[str] | None = None) -> np.ndarray:
    """Frames (each (H, W, 3)) laid out in a grid of ``columns`` (blank cells black), each with its label
    written in its top-left corner."""
    from PIL import Image, ImageDraw

    if not frames:
        raise ValueError("tile: no frames")
    h, w = frames[0].shape[:2]
    columns = max(1, min(columns, len(frames)))
    rows = -(-len(frames) // columns)
    grid = Image.new("RGB", (columns * w, rows * h))
    draw = ImageDraw.Draw(grid)
    for i, frame in enumerate(frames):
        x, y = (i % columns) * w, (i // columns) * h
        grid.paste(Image.fromarray(frame), (x, y))
        if labels is not None:
            draw.text((x + 4, y + 2), labels[i], fill=(255, 255, 255))
    return np.asarray(grid)


def write_video(path: str, frames: Sequence[np.ndarray] | np.ndarray, fps: float) -> str:
    """Write frames (T, H, W, 3) uint8 as a video at ``fps``; returns the path written (see the module
    docstring: an .mp4 without imageio-ffmpeg or ffmpeg becomes a .gif beside it, with a warning)."""
    frames = np.asarray(frames, np.uint8)
    if frames.ndim != 4 or frames.shape[-1] != 3 or len(frames) == 0:
        raise ValueError(f"write_video: frames must be (T, H, W, 3) uint8 with T >= 1, got {frames.shape}")
    root, ext = os.path.splitext(path)
    ext = ext.lower()
    if ext == ".mp4":
        writer = _mp4_writer()
        if writer is not None:
            atomic_write(path, lambda tmp: writer(tmp, frames, fps), ".mp4")
            return path
        warnings.warn(f"no mp4 writer here (pip install imageio imageio-ffmpeg, or put ffmpeg on the PATH): "
                      f"writing {root}.gif instead of {path}", stacklevel=2)
        path, ext = root + ".gif", ".gif"
    if ext != ".gif":
        raise ValueError(f"write_video: {path!r} must end in .mp4 or .gif")
    atomic_write(path, lambda tmp: _write_gif(tmp, frames, fps), ".gif")
    return path


def _write_gif(path: str, frames: np.ndarray, fps: float) -> None:
    from PIL import Image

    images = [Image.fromarray(f) for f in frames]
    images[0].save(path, format="GIF", save_all=True, append_images=images[1:], loop=0,
                   duration=max(20, int(round(1000.0 / fps))))


def _mp4_writer() -> Callable[[str, np.ndarray, float], None] | None:
    """A function writing frames as H.264 mp4, or None when neither imageio-ffmpeg nor ffmpeg is here."""
    try:
        import imageio.v2 as imageio
        import imageio_ffmpeg  # noqa: F401  (imageio's mp4 plugin)

        def write(path: str, frames: np.ndarray, fps: float) -> None:
            imageio.mimwrite(path, list(frames), fps=fps, format="FFMPEG", codec="libx264", macro_block_size=2)

        return write
    except ImportError:
        pass
    binary = shutil.which("ffmpeg")
    if binary is None:
        return None

    def write_ffmpeg(path: str, frames: np.ndarray, fps: float) -> None:
        t, h, w, _ = frames.shape
        # libx264 with yuv420p needs even sizes: pad by one black row/column where odd.
        cmd = [binary, "-y", "-loglevel", "error", "-f", "rawvideo", "-pix_fmt", "rgb24", "-s", f"{w}x{h}",
               "-r", f"{fps}", "-i", "-", "-vf", "pad=ceil(iw/2)*2:ceil(ih/2)*2", "-pix_fmt", "yuv420p",
               "-vcodec", "libx264", "-f", "mp4", path]
        subprocess.run(cmd, input=np.ascontiguousarray(frames).tobytes(), check=True)

    return write_ffmpeg
