"""Pictures of samples and predictions, drawn as the paper's figures: the semantic crop, the plan nodes
coloured by feature, the ground truth, and the predicted modes (line width by probability)."""

from __future__ import annotations

import numpy as np
from PIL import Image, ImageDraw

from tridentnet.data.plan import CROSSING, PRESENT, STOP_OR_SIGNAL, TRAVERSED
from tridentnet.frames import ego_to_image
from tridentnet.semantic import ids_to_colors

NODE_COLOURS = {"planned": (0, 160, 255), "traversed": (255, 200, 0), "stop_or_signal": (255, 0, 0),
                "crossing": (0, 255, 255)}
TRUTH = (0, 255, 0)
MODE = (255, 140, 0)
BEST = (255, 255, 0)
PRIOR_BEST = (220, 0, 0)  # the prior's arg-max, where the selection rule drives another mode


def _node_colour(flags: int) -> tuple[int, int, int]:
    if flags & STOP_OR_SIGNAL:
        return NODE_COLOURS["stop_or_signal"]
    if flags & CROSSING:
        return NODE_COLOURS["crossing"]
    return NODE_COLOURS["traversed" if flags & TRAVERSED else "planned"]


def render_sample(
    semantic: np.ndarray,  # (S, S) class ids
    resolution: float,
    plan_xy: np.ndarray | None = None,  # (N, 2) ego frame
    plan_flags: np.ndarray | None = None,  # (N,)
    target: np.ndarray | None = None,  # (H, 2)
    means: np.ndarray | None = None,  # (K, H, 2)
    probabilities: np.ndarray | None = None,  # (K,)
    scale: int = 2,
    chosen: int | None = None,  # the mode drawn as the model's trajectory (default: the most likely)
) -> Image.Image:
    """An RGB picture of one sample, ``scale`` times the crop's size; forward is up, left is left."""
    size = semantic.shape[0]
    image = Image.fromarray(ids_to_colors(semantic)).resize((size * scale, size * scale), Image.Resampling.NEAREST)
    draw = ImageDraw.Draw(image)

    def points(xy: np.ndarray) -> list[tuple[float, float]]:
        rows, cols = ego_to_image(xy, size, resolution)
        return list(zip((cols * scale).tolist(), (rows * scale).tolist(), strict=True))

    if plan_xy is not None and plan_flags is not None:
        present = (plan_flags & PRESENT) > 0
        draw.line(points(plan_xy[present]), fill=(30, 30, 30), width=scale)
        for (x, y), flags in zip(points(plan_xy[present]), plan_flags[present], strict=True):
            r = 2.5 * scale
            draw.ellipse((x - r, y - r, x + r, y + r), fill=_node_colour(int(flags)), outline=(0, 0, 0))
    if means is not None:
        probs = probabilities if probabilities is not None else np.full(len(means), 1.0 / len(means))
        top = int(np.argmax(probs))
        best = top if chosen is None else chosen
        for k in sorted(np.argsort(probs), key=lambda k: k in (top, best)):  # the two picks drawn last
            width = max(1, round(1 + 6 * float(probs[k])))
            colour = BEST if k == best else PRIOR_BEST if k == top else MODE
            draw.line([(size * scale / 2, size * scale / 2), *points(means[k])], fill=colour, width=width)
    if target is not None:
        pts = points(target)
        draw.line([(size * scale / 2, size * scale / 2), *pts], fill=TRUTH, width=scale)
        for x, y in pts:
            draw.ellipse((x - 1.5 * scale, y - 1.5 * scale, x + 1.5 * scale, y + 1.5 * scale), fill=TRUTH)
    c = size * scale / 2
    draw.polygon([(c, c - 4 * scale), (c - 3 * scale, c + 3 * scale), (c + 3 * scale, c + 3 * scale)],
                 fill=(255, 255, 255), outline=(0, 0, 0))
    return image
