"""Augmentation turns crop, plan and target together: a marked cell follows its point through the one pixel
transform, whatever the angle."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from tridentnet.frames import ego_to_pixel
from tridentnet.training.augment import AugmentConfig, augment_batch, rotate_images, rotate_points


@pytest.mark.parametrize("degrees", [0.0, 7.0, -12.5, 90.0])
def test_a_marked_cell_follows_its_point(degrees: float) -> None:
    size, r = 400, 0.2
    point = np.array([12.3, -4.1])  # metres ahead, right of the ego
    row, col = ego_to_pixel(point, size, r)
    crop = torch.zeros(1, 1, size, size, dtype=torch.uint8)
    crop[0, 0, row - 2:row + 3, col - 2:col + 3] = 4  # a 1 m blob of sidewalk around the point
    angle = torch.tensor([math.radians(degrees)])
    turned = rotate_images(crop, angle)[0, 0]
    moved = rotate_points(torch.from_numpy(point)[None], angle)[0].numpy()
    # by hand: counter-clockwise by the angle
    c, s = math.cos(angle.item()), math.sin(angle.item())
    assert moved == pytest.approx([c * point[0] - s * point[1], s * point[0] + c * point[1]])
    r2, c2 = ego_to_pixel(moved, size, r)
    assert turned[r2, c2] == 4  # the blob is where the point went
    assert int((turned == 4).sum()) in range(16, 36)  # and only there, about its size


def test_augment_batch_turns_everything_consistently() -> None:
    batch = {"semantic": torch.ones(3, 400, 400, dtype=torch.uint8), "target": torch.randn(3, 10, 2) * 10,
             "plan": torch.cat([torch.randn(3, 40, 2) * 20, torch.full((3, 40, 1), 2.0)], -1),
             "plan_xy": torch.randn(3, 40, 2)}
    batch["plan"][:, :5] = 0.0  # padding slots
    gen = torch.Generator().manual_seed(0)
    out = augment_batch(batch, AugmentConfig(rotation_deg=10.0), gen)
    assert torch.allclose(out["target"].norm(dim=-1), batch["target"].norm(dim=-1), atol=1e-5)  # a rotation
    assert not torch.allclose(out["target"], batch["target"])
    assert (out["plan"][:, :5] == 0).all() and (out["plan"][..., 2] == batch["plan"][..., 2]).all()
    assert out["semantic"].dtype == torch.uint8 and set(out["semantic"].unique().tolist()) <= {0, 1}
    # the angle each sample got is the same for its target and its plan
    ang_t = torch.atan2(out["target"][:, 0, 1], out["target"][:, 0, 0]) - torch.atan2(batch["target"][:, 0, 1],
                                                                                        batch["target"][:, 0, 0])
    ang_p = torch.atan2(out["plan"][:, 7, 1], out["plan"][:, 7, 0]) - torch.atan2(batch["plan"][:, 7, 1],
                                                                                  batch["plan"][:, 7, 0])
    wrap = lambda a: torch.remainder(a + math.pi, 2 * math.pi) - math.pi  # noqa: E731
    assert torch.allclose(wrap(ang_t), wrap(ang_p), atol=1e-4) and (wrap(ang_t).abs() <= math.radians(10) + 1e-5).all()
    assert augment_batch(batch, AugmentConfig(), gen) is batch  # off: untouched
