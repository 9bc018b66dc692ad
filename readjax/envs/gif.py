"""Write a sequence of RGB frames as an animated GIF (Pillow), for any task's `render`."""

from __future__ import annotations

import os
from collections.abc import Sequence

import numpy as np
from PIL import Image


def write_gif(frames: Sequence[np.ndarray], path: str | os.PathLike, fps: float = 3.0, scale: int = 1) -> str:
    """Save `frames` (H, W, 3 uint8 each) to `path`; returns the path. The last frame is held longer."""
    if not len(frames):
        raise ValueError("write_gif needs at least one frame")
    images = [Image.fromarray(np.asarray(f, np.uint8)) for f in frames]
    if scale != 1:
        images = [im.resize((im.width * scale, im.height * scale), Image.NEAREST) for im in images]
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    ms = int(1000 / fps)
    images[0].save(path, save_all=True, append_images=images[1:], loop=0,
                   duration=[ms] * (len(images) - 1) + [ms * 4])
    return str(path)
