"""Figures 4 and 5 of the paper, drawn from our runs: DAC failure cases of both models, and one junction under
three plans. Panels are ``viz.render_sample`` pictures (forward up), with the models' trajectories over them."""

from __future__ import annotations

import numpy as np
from PIL import Image, ImageDraw

from tridentnet.frames import ego_to_image
from tridentnet.viz import render_sample

# one colour per model in Figure 4, per commanded branch in Figure 5 (straight white: magenta was lost on sidewalks)
MODEL_COLOURS = ((230, 0, 0), (255, 230, 0))
BRANCH_COLOURS = {"left": (0, 120, 255), "straight": (255, 255, 255), "right": (255, 120, 0)}
SCALE = 1  # panels at the crop's own size (400 px): small PNGs


def _line(draw: ImageDraw.ImageDraw, xy: np.ndarray, size: int, resolution: float, colour: tuple[int, int, int],
          width: int) -> None:
    rows, cols = ego_to_image(xy, size, resolution)
    c = size * SCALE / 2
    draw.line([(c, c), *zip((cols * SCALE).tolist(), (rows * SCALE).tolist(), strict=True)], fill=colour,
              width=width)


def panel(semantic: np.ndarray, resolution: float, plan_xy: np.ndarray, plan_flags: np.ndarray,
          target: np.ndarray | None, trajectories: list[tuple[np.ndarray, tuple[int, int, int]]],
          title: str) -> Image.Image:
    """One sample: its crop, plan nodes, ground truth (green) and the given trajectories (H, 2) in colour."""
    image = render_sample(semantic, resolution, plan_xy, plan_flags, target, scale=SCALE)
    draw = ImageDraw.Draw(image)
    size = semantic.shape[0]
    for xy, colour in trajectories:
        _line(draw, xy, size, resolution, colour, 3)
    draw.rectangle((0, 0, size * SCALE, 14), fill=(0, 0, 0))
    draw.text((3, 1), title, fill=(255, 255, 255))
    return image


def grid(rows: list[list[Image.Image]], caption: str) -> Image.Image:
    """Panels in rows, 4 px apart, with a caption line at the bottom."""
    w = max(sum(p.width for p in row) + 4 * (len(row) - 1) for row in rows)
    h = sum(max(p.height for p in row) for row in rows) + 4 * (len(rows) - 1) + 18
    out = Image.new("RGB", (w, h), (255, 255, 255))
    y = 0
    for row in rows:
        x = 0
        for p in row:
            out.paste(p, (x, y))
            x += p.width + 4
        y += max(p.height for p in row) + 4
    ImageDraw.Draw(out).text((3, h - 15), caption, fill=(0, 0, 0))
    return out
