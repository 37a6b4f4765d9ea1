"""The grid of the kernel coarse-graining (docs/physics.md §4, "Kernel coarse-graining"): dense
per-cell sums and the scatter of kernel weights onto them, for points (grain centres, wall
contact points) and segments (branch vectors).

A row's weights cover the cells within the kernel's reach (its stencil, (2k + 1)² cells, or the
fixed columns of the scale study); they are computed for at most ``CHUNK_ENTRIES`` (row, cell)
pairs at once and scattered as one sparse matrix product, Wᵀ Q, for all the row's quantities Q.
A weight is φ c², the kernel's value at the cell centre times the cell area.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np
from scipy import sparse

from drumrheo.errors import DatasetError
from drumrheo.fields.kernels import Kernel

#: Per-cell sums of the pass. As SUM_COLUMNS (lab ``_lab`` and drum-frame momentum, drum-frame
#: flux ``m_u?_u?``, contact moment ``s_ab`` = Σ ℓ_a f_b), plus what the momentum balance needs:
#: the lab-frame momentum flux ``mv_*`` and the walls' force on the grains at the contact points
#: ``b_x``, ``b_z`` (the boundary force density of Weinhart et al. 2012).
CG_SUMS = ("n", "m", "m_ux", "m_uz", "m_ux_lab", "m_uz_lab", "m_ux_ux", "m_ux_uz", "m_uz_uz",
           "mv_xx", "mv_xz", "mv_zz", "s_xx", "s_xz", "s_zx", "s_zz", "area", "b_x", "b_z")
#: Largest number of (row, cell) weights held at once.
CHUNK_ENTRIES = 1 << 21


@dataclass
class CGGrid:
    """Dense sums on the cells (ix, iz), |ix|, |iz| ≤ half, flattened to
    (ix + half)·side + iz + half."""

    cell: float
    half: int
    sums: dict[str, np.ndarray] = field(default_factory=dict)
    #: sums created when first added to (a row group's partial sums) instead of all at once
    lazy: bool = False

    def __post_init__(self) -> None:
        if not self.lazy:
            for k in CG_SUMS:
                self.sums.setdefault(k, np.zeros(self.size))

    def add(self, other: CGGrid) -> None:
        for k, v in other.sums.items():
            if k in self.sums:
                self.sums[k] += v
            else:
                self.sums[k] = v.copy()

    @property
    def side(self) -> int:
        return 2 * self.half + 1

    @property
    def size(self) -> int:
        return self.side * self.side

    def index(self, ix: np.ndarray, iz: np.ndarray) -> np.ndarray:
        h = self.half
        if ix.size and (np.abs(ix).max() > h or np.abs(iz).max() > h):
            raise DatasetError(f"grain or contact beyond {h * self.cell:g} d of the drum centre "
                               "(positions must be centred on the drum)")
        return (ix + h) * self.side + (iz + h)

    def scatter(self, idx: np.ndarray, wts: np.ndarray, q: dict[str, np.ndarray]) -> None:
        """sums[k] += Σ_rows wts[row, :] q[k][row] at idx[row, :], for every k in q."""
        rows, per = idx.shape
        indptr = np.arange(0, rows * per + 1, per, dtype=idx.dtype)
        mat = sparse.csr_matrix((wts.ravel(), idx.ravel(), indptr), shape=(rows, self.size))
        names = list(q)
        out = mat.T @ np.column_stack([q[k] for k in names])
        for col, k in enumerate(names):
            if k in self.sums:
                self.sums[k] += out[:, col]
            else:
                self.sums[k] = out[:, col].copy()

    def grid2d(self, name: str) -> np.ndarray:
        if name not in self.sums:
            return np.zeros((self.side, self.side))
        return self.sums[name].reshape(self.side, self.side)


def _axis(grid: CGGrid, centre: np.ndarray, reach: float, cols: tuple[int, int] | None
          ) -> np.ndarray:
    """Cell indices along one axis around ``centre`` (d): the 2k + 1 within ``reach``, or the
    fixed range ``cols`` (absolute indices, the same for every row)."""
    if cols is not None:
        span = np.arange(cols[0], cols[1] + 1)
        return np.broadcast_to(span, (len(centre), span.size))
    k = math.ceil(reach / grid.cell)
    return np.rint(centre / grid.cell).astype(np.int64)[:, None] + np.arange(-k, k + 1)


def _flat(grid: CGGrid, ix: np.ndarray, iz: np.ndarray) -> np.ndarray:
    grid.index(ix[:, [0, -1]].ravel(), iz[:, [0, -1]].ravel())  # bounds: the extremes suffice
    # int32, the sparse product's own index type (a grid has far fewer than 2³¹ cells)
    row = ((ix + grid.half) * grid.side).astype(np.int32)
    flat = row[:, :, None] + (iz + grid.half).astype(np.int32)[:, None, :]
    return flat.reshape(len(ix), -1)


def _near(x: np.ndarray, reach: float, cell: float, cols: tuple[int, int] | None) -> np.ndarray:
    """The rows that reach a cell of the column range ``cols`` (all rows without one)."""
    if cols is None:
        return np.ones(x.shape, dtype=bool)
    return (x >= cols[0] * cell - reach) & (x <= cols[1] * cell + reach)


def _chunks(n: int, per_row: int) -> Iterator[slice]:
    step = max(1, CHUNK_ENTRIES // max(per_row, 1))
    for s in range(0, n, step):
        yield slice(s, min(n, s + step))


def add_points(grid: CGGrid, kernel: Kernel, x: np.ndarray, z: np.ndarray,
               q: dict[str, np.ndarray], cols: tuple[int, int] | None = None) -> None:
    """Σ q φ(r − x_i) c² on the grid, points (x, z) in d; only on the cells ix ∈ ``cols`` when
    given (the x = 0 columns of the scale study)."""
    reach, c = kernel.support, grid.cell
    sel = _near(x, reach, c, cols)
    x, z = x[sel], z[sel]
    q = {k: v[sel] for k, v in q.items()}
    nx = cols[1] - cols[0] + 1 if cols is not None else 2 * math.ceil(reach / c) + 1
    per = nx * (2 * math.ceil(reach / c) + 1)
    for sl in _chunks(len(x), per):
        ix, iz = _axis(grid, x[sl], reach, cols), _axis(grid, z[sl], reach, None)
        dx, dz = ix * c - x[sl, None], iz * c - z[sl, None]
        if kernel.kind == "gauss":  # separable: one outer product per row
            wts = (kernel.axis_factor(dx) * (c * c))[:, :, None] * kernel.axis_factor(dz)[:, None]
        else:
            wts = kernel.value(dx[:, :, None] ** 2 + dz[:, None, :] ** 2) * (c * c)
        grid.scatter(_flat(grid, ix, iz), wts.reshape(len(ix), -1),
                     {k: v[sl] for k, v in q.items()})


def add_segments(grid: CGGrid, kernel: Kernel, ax: np.ndarray, az: np.ndarray, bx: np.ndarray,
                 bz: np.ndarray, q: dict[str, np.ndarray], cols: tuple[int, int] | None = None
                 ) -> None:
    """Σ q ∫₀¹ φ(r − A − s(B − A)) ds c² on the grid, segments A → B in d (``cols`` as in
    :func:`add_points`)."""
    if not len(ax):
        return
    c = grid.cell
    mx, mz = 0.5 * (ax + bx), 0.5 * (az + bz)
    # the stencil around the midpoint covers the support around every point of the segment
    reach = kernel.support + 0.5 * float(np.max(np.maximum(np.abs(bx - ax), np.abs(bz - az))))
    sel = _near(mx, reach, c, cols)
    ax, az, bx, bz, mx, mz = ax[sel], az[sel], bx[sel], bz[sel], mx[sel], mz[sel]
    q = {k: v[sel] for k, v in q.items()}
    nx = cols[1] - cols[0] + 1 if cols is not None else 2 * math.ceil(reach / c) + 1
    per = nx * (2 * math.ceil(reach / c) + 1)
    for sl in _chunks(len(ax), per):
        ix, iz = _axis(grid, mx[sl], reach, cols), _axis(grid, mz[sl], reach, None)
        n = len(ix)
        if kernel.kind == "gauss":
            wts = _gauss_line(kernel, ax[sl], az[sl], bx[sl], bz[sl], ix * c, iz * c, c * c)
        else:
            shape = (n, ix.shape[1], iz.shape[1])
            gx = np.broadcast_to((ix * c)[:, :, None], shape).reshape(n, -1)
            gz = np.broadcast_to((iz * c)[:, None, :], shape).reshape(n, -1)
            wts = kernel.line_mean(ax[sl, None], az[sl, None], bx[sl, None], bz[sl, None], gx,
                                   gz) * (c * c)
        grid.scatter(_flat(grid, ix, iz), wts, {k: v[sl] for k, v in q.items()})


def gauss_nodes(span_w: float) -> int:
    """Gauss–Legendre nodes for the Gaussian's mean along a segment of ``span_w`` widths, the
    rule ⌈3 + 2.5 span⌉: worst errors measured against the closed form, relative to the largest
    weight, 9·10⁻¹² (6 nodes, span 1.15, a contact of 1.15 d at w = 1 d), 3·10⁻⁸ → 4·10⁻¹⁵
    (8 → 10 nodes, span 2.3; the rule takes 9), 10⁻¹³ (12, span 3.8; the rule takes 13); the
    error falls faster than geometrically with the nodes (an entire integrand)."""
    return max(4, math.ceil(3.0 + 2.5 * span_w))


def _gauss_line(kernel: Kernel, ax: np.ndarray, az: np.ndarray, bx: np.ndarray, bz: np.ndarray,
                gx: np.ndarray, gz: np.ndarray, scale: float = 1.0) -> np.ndarray:
    """``scale`` × the Gaussian's mean along each segment at the cells gx[row] × gz[row]
    (rows, k_x k_z).
    At each quadrature node the Gaussian is separable, so the weights are one small matrix
    product per segment, Σ_q ω_q g(x − x_q) g(z − z_q): ~10× fewer operations than the closed
    form's exp and two erf per cell."""
    span = float(np.max(np.hypot(bx - ax, bz - az))) / kernel.w
    s, ws = np.polynomial.legendre.leggauss(gauss_nodes(span))
    s, ws = 0.5 * (s + 1.0), 0.5 * ws
    qx = ax[:, None] + s * (bx - ax)[:, None]
    qz = az[:, None] + s * (bz - az)[:, None]
    fx = kernel.axis_factor(gx[:, :, None] - qx[:, None, :]) * (ws * scale)
    fz = kernel.axis_factor(gz[:, None, :] - qz[:, :, None])  # (rows, nodes, k_z): contiguous
    return np.matmul(fx, fz).reshape(len(ax), -1)
