"""refiner.silhouette: the dead-zone silhouette potential, the step-free feature image, the indicators."""

from __future__ import annotations

import numpy as np
import torch

from refiner.silhouette import fill_ring, instance_indicators, silhouette_potential


def _disc(h=41, w=41, r=10, cy=20, cx=20):
    yy, xx = np.mgrid[:h, :w]
    return ((yy - cy) ** 2 + (xx - cx) ** 2 <= r * r).astype(np.int32)


def test_potential_has_a_dead_zone_and_bounded_ramps():
    inst = _disc()
    psi = silhouette_potential(inst, 1, band_px=3.0, ramp_px=4.0)[0]
    assert psi.shape == inst.shape and psi.dtype == np.float32
    row = psi[20]  # through the centre: x = 10..30 inside (r = 10)
    assert row[20] == -1.0  # deep inside: full reward
    assert row[0] == 1.0  # 10 px outside: full cost
    assert np.all(row[8:13] == 0.0)  # within 3 px of the boundary at x = 10 (both sides): no force
    assert np.all(row[28:33] == 0.0)
    assert 0.0 < row[6] < 1.0 and -1.0 < row[15] < 0.0  # the ramps
    assert np.all(np.abs(psi) <= 1.0)


def test_potential_of_an_unobserved_object_is_zero():
    psi = silhouette_potential(_disc(), 2, band_px=1.0, ramp_px=2.0)
    assert np.any(psi[0] != 0) and np.all(psi[1] == 0)


def _fill_ring_dense(A_R, inst):
    """fill_ring as a dense 3×3 box filter: avg_pool2d(A·m) / avg_pool2d(m) on the background ring."""
    m = (inst > 0).to(A_R.dtype)[None, None]
    num = torch.nn.functional.avg_pool2d(A_R[None] * m, 3, stride=1, padding=1)[0]
    den = torch.nn.functional.avg_pool2d(m, 3, stride=1, padding=1)[0]
    return torch.where(m[0] > 0, A_R, torch.where(den > 0, num / den.clamp(min=1e-6), A_R))


def test_fill_ring_equals_the_dense_box_filter_bit_for_bit():
    """The ring-only computation sums like avg_pool2d: equal bits, for both memory layouts and with objects
    cut by the image border."""
    g = torch.Generator().manual_seed(0)
    inst = torch.zeros(60, 90, dtype=torch.int32)
    inst[5:40, 0:30] = 1
    inst[20:60, 40:85] = 2
    inst[0:4, 86:90] = 3
    inst[torch.rand(60, 90, generator=g) < 0.05] = 0
    hwc = torch.randn(60, 90, 3, generator=g) * (inst > 0)[..., None]
    for A in (hwc.permute(2, 0, 1), hwc.permute(2, 0, 1).contiguous()):
        out = fill_ring(A, inst)
        assert torch.equal(out, _fill_ring_dense(A, inst))
        assert out.data_ptr() != A.data_ptr()
    assert torch.equal(fill_ring(hwc[..., :0].permute(2, 0, 1), inst), hwc[..., :0].permute(2, 0, 1))


def test_fill_ring_removes_the_step_to_the_background():
    inst = torch.as_tensor(_disc())
    ramp = torch.linspace(0.2, 1.0, 41)[None, None, :].expand(1, 41, 41).clone()
    A = ramp * (inst > 0)
    filled = fill_ring(A, inst)
    inside = inst > 0
    assert torch.equal(filled[0][inside], A[0][inside])  # object pixels untouched
    ring = (torch.nn.functional.max_pool2d(inside[None, None].float(), 3, 1, 1)[0, 0] > 0) & ~inside
    assert (filled[0][ring] > 0.15).all()  # ring carries features, not 0
    far = ~(torch.nn.functional.max_pool2d(ring[None, None].float(), 3, 1, 1)[0, 0] > 0) & ~inside
    assert (filled[0][far] == 0).all()  # background beyond the ring stays 0
    # Central difference at the left edge pixel now follows the ramp (step ~0.4 before the fill).
    y, x = 20, 10
    step_before = abs(float(A[0, y, x + 1] - A[0, y, x - 1])) / 2
    step_after = abs(float(filled[0, y, x + 1] - filled[0, y, x - 1])) / 2
    assert step_before > 0.1 and step_after < 0.05


def test_instance_indicators():
    inst = torch.tensor([[0, 1, 2], [2, 2, 0]])
    S = instance_indicators(inst, 3)
    assert S.shape == (3, 2, 3)
    assert S[0].tolist() == [[0, 1, 0], [0, 0, 0]] and S[1].tolist() == [[0, 0, 1], [1, 1, 0]]
    assert S[2].sum() == 0
