"""Grid operations of drumrheo.fields.tensors on hand-made arrays."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drumrheo.fields.sums import SUM_COLUMNS, SpeedInfo, spread_overlaps
from drumrheo.fields.tensors import derive, masked_gradient, principal_angle_deg, wrap_deg


def test_masked_gradient_centred_one_sided_and_isolated() -> None:
    # f = x² on spacing h = 0.5: centred difference of a quadratic is exact (2x), one-sided is
    # the slope of the chord; an isolated valid cell has no gradient; masked cells stay NaN
    h = 0.5
    x = np.arange(8) * h
    f = (x**2)[:, None] * np.ones((1, 2))
    valid = np.ones_like(f, dtype=bool)
    valid[4] = False  # a hole
    valid[6] = False  # cell 5 is left between two holes, cell 7 at the edge next to one
    g = masked_gradient(f, valid, h, axis=0)
    assert g[1, 0] == pytest.approx(2 * x[1])  # centred
    assert g[2, 0] == pytest.approx(2 * x[2])
    assert g[0, 0] == pytest.approx((f[1, 0] - f[0, 0]) / h)  # one-sided at the edge
    assert g[3, 0] == pytest.approx((f[3, 0] - f[2, 0]) / h)  # one-sided next to the hole
    assert math.isnan(g[5, 0])  # both neighbours (4, 6) masked → NaN
    assert math.isnan(g[7, 0])  # edge cell whose only neighbour is masked
    assert math.isnan(g[4, 0]) and math.isnan(g[6, 0])  # masked cells themselves
    # along the other axis the field is constant: zero gradient where defined
    gz = masked_gradient(f, valid, h, axis=1)
    assert np.nanmax(np.abs(gz)) == 0.0


def test_principal_angle_and_wrap() -> None:
    # diag(2, 1) → 0°, diag(1, 2) → 90°, [[0, 1], [1, 0]] → 45°, [[0, −1], [−1, 0]] → −45°
    assert principal_angle_deg(np.array(2.0), np.array(0.0), np.array(1.0)) == 0.0
    assert principal_angle_deg(np.array(1.0), np.array(0.0), np.array(2.0)) == 90.0
    assert principal_angle_deg(np.array(0.0), np.array(1.0), np.array(0.0)) == 45.0
    assert principal_angle_deg(np.array(0.0), np.array(-1.0), np.array(0.0)) == -45.0
    np.testing.assert_allclose(
        wrap_deg(np.array([0.0, 90.0, -90.0, 100.0, -100.0, 179.0, 270.0])),
        [0.0, 90.0, 90.0, -80.0, 80.0, -1.0, 90.0],
    )


def test_spread_overlaps_moves_primitives_to_neighbours() -> None:
    # one centre cell (2, 2) with chosen primitives: each neighbour gets its piece, total kept
    grid = {k: np.zeros((5, 5)) for k in SUM_COLUMNS}
    vals = {"area": 1.0, "seg_l": 0.2, "seg_r": 0.1, "seg_d": 0.15, "seg_u": 0.05,
            "k_ld": 0.02, "k_lu": 0.01, "k_rd": 0.03, "k_ru": 0.0}
    for k, v in vals.items():
        grid[k][2, 2] = v
    out = spread_overlaps(grid)
    assert out.sum() == pytest.approx(1.0, rel=1e-15)
    assert out[1, 1] == 0.02 and out[1, 3] == 0.01 and out[3, 1] == 0.03
    assert out[1, 2] == pytest.approx(0.2 - 0.02 - 0.01)
    assert out[2, 3] == pytest.approx(0.05 - 0.01 - 0.0)
    assert out[2, 2] == pytest.approx(1 - 0.5 + 0.06)


def test_derive_masks_dilute_cells() -> None:
    # a 3×3 grid of sums with one dilute cell: it gets no strain rate; its neighbours use
    # one-sided differences
    info = SpeedInfo(rpm=6.0, omega=0.6, density=1000.0, mean_diameter=1.0, drum_radius=10.0,
                     gravity=9.81, runs=[0], frames_per_run={0: 1})
    grid = {k: np.zeros((5, 5)) for k in SUM_COLUMNS}
    for i in range(1, 4):
        for j in range(1, 4):
            grid["n"][i, j] = 1
            grid["m"][i, j] = 1.0
            grid["m_ux"][i, j] = 1.0 * j  # u_x = z index: du/dz = 1 per cell (h = 1 m)
            grid["m_ux_ux"][i, j] = 1.0 * j * j  # no fluctuation: Σ m u² = M u²
            grid["area"][i, j] = 0.8
            grid["s_xx"][i, j] = grid["s_zz"][i, j] = -1.0
    grid["area"][2, 3] = 0.01  # dilute
    f = derive(grid, 1.0, info, 1.0, nu_min=0.1)
    assert math.isnan(f["gdot_norm"][2, 3])
    assert f["gdot_xz"][2, 2] == pytest.approx(0.5)  # one-sided: (u[2,2] − u[2,1]) / h, ½
    assert f["gdot_xz"][1, 2] == pytest.approx(0.5)  # centred
    assert f["P"][2, 2] == pytest.approx(1.0)
