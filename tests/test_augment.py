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


def test_plan_noise_moves_the_plan_alone() -> None:
    """Plan noise: present nodes go to R(angle) p + shift (checked against the angle and shift recovered from two
    nodes), empty slots and feature codes stay, crop and target are untouched."""
    g = torch.Generator().manual_seed(0)
    xy = torch.randn(4, 40, 2, generator=g) * 20
    flags = torch.ones(4, 40, dtype=torch.uint8)
    flags[:, :6] = 0
    xy[:, :6] = 0.0
    plan = torch.cat([xy, torch.full((4, 40, 1), 1.0)], -1) * (flags > 0)[..., None]
    batch = {"semantic": torch.randint(0, 6, (4, 400, 400), generator=g, dtype=torch.uint8),
             "target": torch.randn(4, 10, 2, generator=g), "plan": plan, "plan_xy": xy, "plan_flags": flags}
    out = augment_batch(batch, AugmentConfig(plan_shift_m=1.5, plan_rotation_deg=5.0), torch.Generator().manual_seed(1))
    assert out["semantic"] is batch["semantic"] and out["target"] is batch["target"]
    assert (out["plan"][:, :6] == 0).all() and (out["plan_xy"][:, :6] == 0).all()
    assert torch.equal(out["plan"][..., 2], plan[..., 2])
    torch.testing.assert_close(out["plan"][..., :2], out["plan_xy"])
    for i in range(4):  # a rigid motion: recover it from nodes 6 and 7, then it must explain every node
        a, b = xy[i, 6].double(), xy[i, 7].double()
        a2, b2 = out["plan_xy"][i, 6].double(), out["plan_xy"][i, 7].double()
        angle = math.atan2(*(b2 - a2).flip(0)) - math.atan2(*(b - a).flip(0))
        c, s = math.cos(angle), math.sin(angle)
        rot = torch.tensor([[c, -s], [s, c]], dtype=torch.float64)
        shift = a2 - rot @ a
        assert abs(angle) <= math.radians(5.0) + 1e-6 and shift.norm() > 0
        want = xy[i, 6:].double() @ rot.T + shift
        torch.testing.assert_close(out["plan_xy"][i, 6:].double(), want, atol=1e-4, rtol=0)


def test_a_shifted_raster_cell_follows_its_point() -> None:
    """The rasterized plan moves with its nodes: a marked cell lands where R(angle) p + shift lands."""
    size, r = 200, 0.5
    point = np.array([10.2, 6.3])
    row, col = ego_to_pixel(point, size, r)
    image = torch.zeros(1, 3, size, size, dtype=torch.uint8)
    image[0, :, row - 1:row + 2, col - 1:col + 2] = 200
    angle, shift = torch.tensor([math.radians(4.0)]), torch.tensor([[2.0, -3.5]])
    moved = rotate_points(torch.from_numpy(point)[None], angle)[0] + shift[0].double()
    c, s = math.cos(angle.item()), math.sin(angle.item())  # by hand
    assert moved.numpy() == pytest.approx([c * 10.2 - s * 6.3 + 2.0, s * 10.2 + c * 6.3 - 3.5])
    r2, c2 = ego_to_pixel(moved.numpy(), size, r)
    out = rotate_images(image, angle, shift, r)[0]
    assert (out[:, r2, c2] == 200).all() and int((out[0] == 200).sum()) in range(4, 16)


def test_the_opencv_warp_is_grid_samples_nearest_warp() -> None:
    """On a CPU the images are warped by OpenCV; it reads the same input pixels as grid_sample's nearest warp (the
    path for other devices) but for ties at exactly half a pixel, on blocky class maps, with and without a shift."""
    from tridentnet.training.augment import _warp_cpu, _warp_grid

    g = torch.Generator().manual_seed(0)
    blocks = torch.randint(0, 6, (6, 1, 50, 50), generator=g, dtype=torch.uint8)
    images = blocks.repeat_interleave(8, 2).repeat_interleave(8, 3)  # (6, 1, 400, 400)
    angle = (torch.rand(6, generator=g) - 0.5) * 0.6
    c, s = angle.cos(), angle.sin()
    t = (torch.rand(6, 2, generator=g) - 0.5) * 0.2
    theta = torch.stack([torch.stack([c, -s, t[:, 0]], -1), torch.stack([s, c, t[:, 1]], -1)], -2).double()
    same = (_warp_cpu(images, theta.numpy()) == _warp_grid(images, theta)).float().mean().item()
    assert same > 0.9999
