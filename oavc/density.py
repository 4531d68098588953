"""Gaussian mass, centroid and second moment of convex polygons, and the configuration cost.

Everything is computed in whitened coordinates: with the Cholesky factor ``cov = L L^T`` the map
``w = L^{-1} (q - mean)`` sends the cell to a convex polygon and the density to the standard
normal ``phi(w) = exp(-|w|^2 / 2) / (2 pi)``. Two evaluation paths, chosen per cell by the
whitened distance ``s`` from the mean to the cell (the Mahalanobis distance):

* ``s <= FAR_DISTANCE`` (closed form, exact to rounding). Mass by a signed triangle fan from the
  mean: ``M = [winding] - sum_edges sign * (T(h, t_b / h) - T(h, t_a / h))`` with Owen's T function,
  ``h`` the distance from the mean to the edge line and ``t_a, t_b`` the edge end points along it.
  First moment by the divergence theorem, ``int_A w phi = -oint phi n ds`` (an erf integral per
  edge); second moment from ``int_A w_i w_j phi = delta_ij M - oint w_j phi n_i ds``.
* ``s > FAR_DISTANCE`` (scaled, robust where the closed form cancels or underflows). With ``w*``
  the point of the polygon closest to the mean, the factor ``exp(-s^2 / 2)`` is taken out and the
  bounded integrand ``exp(-(|w|^2 - s^2) / 2)`` is integrated on a triangle fan from ``w*``: the
  radial integrals in closed form (erfcx), the angular ones by a graded Gauss-Legendre rule. The
  centroid is computed from the scaled moments, so it stays finite and inside the cell and tends
  to the Mahalanobis-closest point when the mass underflows (beyond about 38 sigma).

Near-singular covariances are regularized: ``cov + COV_REGULARIZATION * trace(cov) * I``.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.special import erfc, erfcx, owens_t

__all__ = [
    "COV_REGULARIZATION",
    "FAR_DISTANCE",
    "cell_costs",
    "configuration_cost",
    "gaussian_mass_centroid",
    "gaussian_mass_centroids",
]

#: Relative floor added to the covariance, ``cov + eps * trace(cov) * I`` (dimensionless).
COV_REGULARIZATION = 1e-12
#: Whitened distance (sigma) from the mean to a cell beyond which the scaled path is used.
FAR_DISTANCE = 5.0

_TWO_PI = 2.0 * np.pi
_SQRT_HALF = np.sqrt(0.5)
_INV_SQRT_2PI = 1.0 / np.sqrt(2.0 * np.pi)
_TAU_NODES, _TAU_WEIGHTS = np.polynomial.legendre.leggauss(16)
_TAU_NODES = 0.5 * (_TAU_NODES + 1.0)
_TAU_WEIGHTS = 0.5 * _TAU_WEIGHTS
_R_NODES, _R_WEIGHTS = np.polynomial.legendre.leggauss(12)
_R_NODES = 0.5 * (_R_NODES + 1.0)
_R_WEIGHTS = 0.5 * _R_WEIGHTS
#: (-1)^j (k + 2j)! / (k! j!), the asymptotic series of E_k in gamma / (2 beta^2).
_ASYMPTOTIC = {
    k: [
        (-1) ** j * math.factorial(k + 2 * j) / (math.factorial(k) * math.factorial(j))
        for j in range(8)
    ]
    for k in (1, 2, 3)
}


# ----------------------------------------------------------------------------------------------
# input handling
# ----------------------------------------------------------------------------------------------


def _as_means(mean, n: int) -> np.ndarray:
    """Validate ``mean`` of shape (2,) or (n, 2); return (n, 2)."""
    m = np.asarray(mean, dtype=float)
    if m.shape == (2,):
        m = np.broadcast_to(m, (n, 2))
    elif m.shape != (n, 2):
        raise ValueError(f"mean must have shape (2,) or ({n}, 2), got {m.shape}")
    if not np.all(np.isfinite(m)):
        raise ValueError("mean contains non-finite values")
    return m


def _as_covs(cov, n: int) -> np.ndarray:
    """Validate a PSD ``cov`` (2, 2) or (n, 2, 2); return it regularized, shape (n, 2, 2)."""
    c = np.asarray(cov, dtype=float)
    if c.shape == (2, 2):
        c = np.broadcast_to(c, (n, 2, 2))
    elif c.shape != (n, 2, 2):
        raise ValueError(f"cov must have shape (2, 2) or ({n}, 2, 2), got {c.shape}")
    if not np.all(np.isfinite(c)):
        raise ValueError("cov contains non-finite values")
    c00, c11 = c[:, 0, 0], c[:, 1, 1]
    trace = c00 + c11
    off = 0.5 * (c[:, 0, 1] + c[:, 1, 0])
    if np.any(np.abs(c[:, 0, 1] - c[:, 1, 0]) > 1e-9 * np.abs(trace)):
        raise ValueError("cov must be symmetric")
    if np.any(trace <= 0.0) or np.any(c00 < 0.0) or np.any(c11 < 0.0):
        raise ValueError("cov must be positive semidefinite with a positive trace")
    if np.any(c00 * c11 - off * off < -1e-9 * trace * trace):
        raise ValueError("cov must be positive semidefinite")
    reg = COV_REGULARIZATION * trace
    out = np.empty((n, 2, 2))
    out[:, 0, 0] = c00 + reg
    out[:, 1, 1] = c11 + reg
    out[:, 0, 1] = out[:, 1, 0] = off
    return out


def _cholesky(covs: np.ndarray) -> np.ndarray:
    """Lower Cholesky factors of (n, 2, 2) positive definite matrices (closed form)."""
    l00 = np.sqrt(covs[:, 0, 0])
    l10 = covs[:, 1, 0] / l00
    l11 = np.sqrt(np.maximum(covs[:, 1, 1] - l10 * l10, COV_REGULARIZATION * covs[:, 1, 1]))
    chol = np.zeros_like(covs)
    chol[:, 0, 0], chol[:, 1, 0], chol[:, 1, 1] = l00, l10, l11
    return chol


class _Edges:
    """All edges of all cells, whitened, flattened into one array per quantity.

    ``a`` and ``b`` (E, 2) are the edge start and end points, ``cell`` (E,) the owning cell,
    ``starts`` the first edge of every non-empty cell (``np.add.reduceat`` offsets).
    """

    def __init__(self, cells, means, chol, shared: bool):
        counts = np.array([len(c) for c in cells], dtype=np.intp)
        self.n, self.counts = len(cells), counts
        self.nonempty = counts > 0
        total = int(counts.sum())
        self.cell = np.repeat(np.arange(self.n), counts)
        self.a = self.b = np.zeros((0, 2))
        self.nxt = self.starts = np.zeros(0, dtype=np.intp)
        if total == 0:
            return
        verts = _concatenate(cells, total)
        if shared:
            inv = np.linalg.inv(chol[0])
            w = (verts - means[0]) @ inv.T
        else:
            q = verts - means[self.cell]
            ch = chol[self.cell]
            wx = q[:, 0] / ch[:, 0, 0]
            w = np.stack([wx, (q[:, 1] - ch[:, 1, 0] * wx) / ch[:, 1, 1]], axis=1)
        self.starts = (np.cumsum(counts) - counts)[self.nonempty]
        self.nxt = np.arange(1, total + 1)
        self.nxt[self.starts + counts[self.nonempty] - 1] = self.starts
        self.a, self.b = w, w[self.nxt]
        area2 = self.sum(_cross(self.a, self.b))
        if np.any(area2 < 0.0):
            self._reverse(area2 < 0.0)

    def _reverse(self, clockwise):
        """Reverse the vertex order of clockwise cells so every polygon is counter-clockwise."""
        starts = np.cumsum(self.counts) - self.counts
        idx = np.arange(len(self.a))
        flip = clockwise[self.cell]
        first, count = starts[self.cell], self.counts[self.cell]
        idx = np.where(flip, 2 * first + count - 1 - idx, idx)
        self.a = self.a[idx]
        self.b = self.a[self.nxt]

    def sum(self, values: np.ndarray) -> np.ndarray:
        """Sum per-edge values (E,) or (E, d) into per-cell values (n,) or (n, d)."""
        out = np.zeros((self.n,) + values.shape[1:])
        if len(values):
            out[self.nonempty] = np.add.reduceat(values, self.starts, axis=0)
        return out

    def min(self, values: np.ndarray) -> np.ndarray:
        """Per-cell minimum of per-edge values (E,) or (E, d); +inf for empty cells."""
        out = np.full((self.n,) + values.shape[1:], np.inf)
        if len(values):
            out[self.nonempty] = np.minimum.reduceat(values, self.starts, axis=0)
        return out


def _concatenate(cells, total: int) -> np.ndarray:
    """Stack all polygons' vertices into one finite (total, 2) float array, or raise ValueError."""
    arrays = [np.asarray(c, dtype=float) for c in cells]
    for i, x in enumerate(arrays):
        if x.size and (x.ndim != 2 or x.shape[1] != 2):
            raise ValueError(f"cells[{i}] must have shape (k, 2), got {x.shape}")
    verts = np.concatenate([x for x in arrays if x.size])
    if not np.all(np.isfinite(verts)):
        raise ValueError("cells contain non-finite coordinates")
    return verts


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """z component of the cross product of rows of (E, 2) arrays."""
    return a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]


# ----------------------------------------------------------------------------------------------
# geometry helpers in whitened coordinates
# ----------------------------------------------------------------------------------------------


def _closest_points(edges: _Edges, query: np.ndarray, cells: np.ndarray):
    """Closest point of each listed (whitened) polygon to its query point.

    Parameters
    ----------
    edges : _Edges
        All cells' whitened edges.
    query : ndarray, shape (n, 2)
        One query point per cell (whitened).
    cells : ndarray of bool, shape (n,)
        Cells to process (all must be non-empty).

    Returns
    -------
    closest : ndarray, shape (n, 2)
        Closest point (the query itself when inside); NaN for cells not processed.
    inside : ndarray of bool, shape (n,)
        Query inside or on the polygon.
    """
    n = edges.n
    closest = np.full((n, 2), np.nan)
    inside = np.zeros(n, dtype=bool)
    sel = np.flatnonzero(cells[edges.cell])
    if sel.size == 0:
        return closest, inside
    cell = edges.cell[sel]
    rel_a = edges.a[sel] - query[cell]
    e = edges.b[sel] - edges.a[sel]
    ee = np.einsum("ij,ij->i", e, e)
    t = np.clip(-np.einsum("ij,ij->i", rel_a, e) / np.where(ee > 0.0, ee, 1.0), 0.0, 1.0)
    p = rel_a + t[:, None] * e
    d2 = np.einsum("ij,ij->i", p, p)
    outside = np.bincount(cell, _cross(e, -rel_a) < 0.0, minlength=n) > 0
    first = np.r_[0, np.flatnonzero(np.diff(cell)) + 1]
    dmin = np.minimum.reduceat(d2, first)
    owner = cell[first]
    best = np.full(n, np.inf)
    best[owner] = dmin
    hit = np.flatnonzero(d2 <= best[cell])
    hit = hit[np.r_[True, np.diff(cell[hit]) != 0]]
    closest[cell[hit]] = query[cell[hit]] + p[hit]
    inside[owner] = ~outside[owner]
    closest[inside] = query[inside]
    return closest, inside


def _keep_inside(edges: _Edges, points: np.ndarray) -> np.ndarray:
    """Points (n, 2) moved onto their cell when rounding left them (slightly) outside."""
    if len(edges.a) == 0:
        return points
    rel = points[edges.cell] - edges.a
    side = _cross(edges.b - edges.a, rel)
    outside = edges.nonempty & (edges.min(side) < 0.0)
    if np.any(outside):
        moved, _ = _closest_points(edges, np.nan_to_num(points), outside)
        points = points.copy()
        points[outside] = moved[outside]
    return points


# ----------------------------------------------------------------------------------------------
# closed-form moments (near path)
# ----------------------------------------------------------------------------------------------


def _near_moments(edges: _Edges):
    """Exact moments of N(0, I) over every whitened cell, plus what picks the path.

    Returns
    -------
    mass : ndarray, shape (n,)
    first : ndarray, shape (n, 2)
    second : ndarray, shape (n, 2, 2)
    dist2 : ndarray, shape (n,)
        Squared distance from the origin to the cell (0 inside; inf for empty cells).
    """
    ax, ay, bx, by = edges.a[:, 0], edges.a[:, 1], edges.b[:, 0], edges.b[:, 1]
    ex, ey = bx - ax, by - ay
    length = np.sqrt(ex * ex + ey * ey)
    safe_len = length + (length == 0.0)
    ux, uy = ex / safe_len, ey / safe_len
    t_a = ax * ux + ay * uy
    t_b = t_a + length
    h_signed = ax * uy - ay * ux  # > 0: origin left of the edge (inside side)
    h = np.abs(h_signed)
    safe_h = np.maximum(h, 1e-300)
    # M = winding - sum sign * (T(h, t_b / h) - T(h, t_a / h))
    mass_e = np.sign(h_signed) * (owens_t(h, t_a / safe_h) - owens_t(h, t_b / safe_h))
    # Phi(t_b) - Phi(t_a), evaluated in the upper tail to avoid cancellation
    flip = t_b <= 0.0
    lo, hi = np.where(flip, -t_b, t_a), np.where(flip, -t_a, t_b)
    g = (
        np.exp(-0.5 * h * h)
        * (_INV_SQRT_2PI * 0.5)
        * (erfc(lo * _SQRT_HALF) - erfc(hi * _SQRT_HALF))
    )
    # int_edge w phi ds = foot * g + u * (phi(a) - phi(b)); flux via the outward normal (uy, -ux)
    phi_v = np.exp(-0.5 * (ax * ax + ay * ay)) / _TWO_PI
    dphi = phi_v - phi_v[edges.nxt]
    line_x = (ax - t_a * ux) * g + ux * dphi
    line_y = (ay - t_a * uy) * g + uy * dphi
    t_c = np.clip(-t_a, 0.0, length)
    cx, cy = ax + t_c * ux, ay + t_c * uy
    sums = edges.sum(
        np.stack([mass_e, -uy * g, ux * g, uy * line_x, uy * line_y, -ux * line_x, -ux * line_y], 1)
    )
    mins = edges.min(np.stack([h_signed + (length == 0.0), cx * cx + cy * cy], 1))
    inside = mins[:, 0] > 0.0
    winding = inside.astype(float)
    boundary = (mins[:, 0] == 0.0) & edges.nonempty
    if np.any(boundary):
        winding[boundary] = _boundary_winding(edges, h_signed, boundary)
    mass = winding + sums[:, 0]
    second = mass[:, None, None] * np.eye(2) - sums[:, 3:].reshape(-1, 2, 2)
    second = 0.5 * (second + second.transpose(0, 2, 1))
    dist2 = np.where(inside, 0.0, mins[:, 1])
    return mass, sums[:, 1:3], second, dist2


def _boundary_winding(edges: _Edges, h_signed, boundary) -> np.ndarray:
    """Winding angle / 2 pi for cells whose boundary passes through the origin (0 if outside)."""
    a, b = edges.a, edges.b
    angle = np.where(h_signed != 0.0, np.arctan2(_cross(a, b), np.einsum("ij,ij->i", a, b)), 0.0)
    outside = edges.sum((h_signed < 0.0).astype(float)) > 0.0
    return np.where(outside, 0.0, edges.sum(angle) / _TWO_PI)[boundary]


# ----------------------------------------------------------------------------------------------
# scaled moments (far path)
# ----------------------------------------------------------------------------------------------


def _radial_moments(beta: np.ndarray, gamma: np.ndarray) -> np.ndarray:
    """E_k = int_0^1 r^k exp(-r beta - r^2 gamma / 2) dr for k = 1, 2, 3; shape (..., 3).

    Three regimes: small exponent (Gauss-Legendre, the integrand is entire and mild), moderate
    ``beta^2 / gamma`` (closed form E_0 with erfcx and the upward recurrence
    ``gamma E_{k+1} = k E_{k-1} - beta E_k + [k = 0] - exp(-beta - gamma / 2)``), and
    ``beta^2 >> gamma`` (series in gamma over incomplete gamma functions).
    """
    out = np.empty(beta.shape + (3,))
    small = beta + 0.5 * gamma <= 2.0
    ratio_big = beta * beta > 400.0 * gamma
    rec = ~small & ~ratio_big
    asymptotic = ~small & ratio_big & (beta >= 40.0)
    series = ~small & ratio_big & (beta < 40.0)
    if np.any(small):
        b, g = beta[small][:, None], gamma[small][:, None]
        f = _R_WEIGHTS * np.exp(-_R_NODES * b - 0.5 * g * _R_NODES**2)
        out[small] = np.stack([(f * _R_NODES**k).sum(axis=1) for k in (1, 2, 3)], axis=1)
    if np.any(rec):
        out[rec] = _radial_recurrence(beta[rec], gamma[rec])
    if np.any(asymptotic):
        out[asymptotic] = _radial_asymptotic(beta[asymptotic], gamma[asymptotic])
    if np.any(series):
        out[series] = _radial_series(beta[series], gamma[series])
    return out


def _radial_asymptotic(beta: np.ndarray, gamma: np.ndarray) -> np.ndarray:
    """E_1..E_3 for beta >= 40, gamma <= beta^2 / 400: series in gamma / (2 beta^2)."""
    x = 0.5 * gamma / (beta * beta)
    out = np.empty(beta.shape + (3,))
    for k in (1, 2, 3):
        acc = np.full_like(x, _ASYMPTOTIC[k][-1])
        for c in _ASYMPTOTIC[k][-2::-1]:
            acc = acc * x + c
        out[:, k - 1] = acc * math.factorial(k) / beta ** (k + 1)
    return out


def _radial_recurrence(beta: np.ndarray, gamma: np.ndarray) -> np.ndarray:
    """E_1..E_3 by the closed form E_0 and the upward recurrence (beta^2 <= 100 gamma)."""
    root = np.sqrt(2.0 * gamma)
    tail = np.exp(-beta - 0.5 * gamma)
    e0 = np.sqrt(np.pi / (2.0 * gamma)) * (erfcx(beta / root) - tail * erfcx((beta + gamma) / root))
    e1 = (1.0 - beta * e0 - tail) / gamma
    e2 = (e0 - beta * e1 - tail) / gamma
    e3 = (2.0 * e1 - beta * e2 - tail) / gamma
    return np.stack([e1, e2, e3], axis=1)


def _radial_series(beta: np.ndarray, gamma: np.ndarray, terms: int = 6) -> np.ndarray:
    """E_1..E_3 as sum_j (-gamma/2)^j / j! F_{k+2j}(beta), F_m = int_0^1 r^m e^{-r beta} dr."""
    from scipy.special import gammainc, gammaln

    orders = np.arange(1, 4 + 2 * terms)
    log_f = gammaln(orders + 1.0) - (orders + 1.0) * np.log(beta)[:, None]
    f = np.exp(log_f) * gammainc(orders + 1.0, beta[:, None])
    j = np.arange(terms)
    coef = np.exp(j * np.log(0.5 * gamma)[:, None] - gammaln(j + 1.0)) * (-1.0) ** j
    return np.stack([(coef * f[:, k - 1 + 2 * j]).sum(axis=1) for k in (1, 2, 3)], axis=1)


def _far_moments(edges: _Edges, nearest: np.ndarray, far: np.ndarray):
    """Scaled moments exp(s^2/2) * (M, S1, S2) of N(0, I) for the cells marked ``far``.

    The fan from the closest point w* (``nearest``) over every edge: radial integrals exact,
    the position along the edge by Gauss-Legendre, graded toward the end nearer to w* in the
    direction of w*. Returns arrays over all n cells (zero where not far).
    """
    n = edges.n
    sel = np.flatnonzero(far[edges.cell])
    mass, first, second = np.zeros(n), np.zeros((n, 2)), np.zeros((n, 2, 2))
    if sel.size == 0:
        return mass, first, second
    cell = edges.cell[sel]
    qs = nearest[cell]
    da, db = edges.a[sel] - qs, edges.b[sel] - qs
    area2 = np.maximum(_cross(da, db), 0.0)
    beta_a, beta_b = np.einsum("ij,ij->i", qs, da), np.einsum("ij,ij->i", qs, db)
    swap = (beta_b < beta_a)[:, None]
    d0, d1 = np.where(swap, db, da), np.where(swap, da, db)
    beta0 = np.maximum(np.minimum(beta_a, beta_b), 0.0)
    scale0 = 1.0 + np.sqrt(np.einsum("ij,ij->i", d0, d0))
    kappa = (np.abs(beta_b - beta_a) / (beta0 + scale0))[:, None]
    graded = kappa > 1e-6
    log1k = np.log1p(kappa)
    safe_k = np.where(graded, kappa, 1.0)
    tau = np.where(graded, np.expm1(_TAU_NODES * log1k) / safe_k, _TAU_NODES)
    jac = np.where(graded, log1k * np.exp(_TAU_NODES * log1k) / safe_k, 1.0)
    d = d0[:, None, :] + tau[:, :, None] * (d1 - d0)[:, None, :]
    beta = np.maximum(np.einsum("ij,ikj->ik", qs, d), 0.0)
    gamma = np.maximum(np.einsum("ikj,ikj->ik", d, d), 1e-300)
    rad = _radial_moments(beta.ravel(), gamma.ravel()).reshape(beta.shape + (3,))
    weight = (area2[:, None] * _TAU_WEIGHTS * jac / _TWO_PI)[:, :, None] * rad
    w1, w2, w3 = weight[..., 0], weight[..., 1], weight[..., 2]
    m_e = w1.sum(axis=1)
    dw2 = np.einsum("ik,ikj->ij", w2, d)
    s1_e = qs * m_e[:, None] + dw2
    ddw3 = np.einsum("ik,ikj,ikl->ijl", w3, d, d)
    cross_term = qs[:, :, None] * dw2[:, None, :]
    s2_e = qs[:, :, None] * qs[:, None, :] * m_e[:, None, None] + cross_term
    s2_e = s2_e + cross_term.transpose(0, 2, 1) + ddw3
    mass = np.bincount(cell, m_e, minlength=n)
    for j in range(2):
        first[:, j] = np.bincount(cell, s1_e[:, j], minlength=n)
        for k in range(2):
            second[:, j, k] = np.bincount(cell, s2_e[:, j, k], minlength=n)
    return mass, first, second


# ----------------------------------------------------------------------------------------------
# public API
# ----------------------------------------------------------------------------------------------


class _Moments:
    """Whitened moments per cell; ``exp(log_scale) * (mass_s, first_s, second_s)`` are true."""

    def __init__(self, cells, mean, cov):
        if isinstance(cells, np.ndarray) and cells.ndim == 2:
            raise ValueError("cells must be a list of (k, 2) arrays, not a single array")
        cells = list(cells)
        n = len(cells)
        shared = np.shape(mean) == (2,) and np.shape(cov) == (2, 2)
        self.means = _as_means(mean, n)
        self.chol = _cholesky(_as_covs(cov, 1 if shared else n))
        if shared:
            self.chol = np.broadcast_to(self.chol, (n, 2, 2))
        edges = _Edges(cells, self.means, self.chol, shared)
        self.nonempty = edges.nonempty
        mass, first, second, dist2 = _near_moments(edges)
        far = self.nonempty & (dist2 > FAR_DISTANCE**2)
        self.log_scale = np.where(far, -0.5 * dist2, 0.0)
        degenerate = self.nonempty & ~(mass > 0.0)
        nearest = None
        if np.any(far | degenerate):
            nearest, _ = _closest_points(edges, np.zeros((n, 2)), far | degenerate)
        if np.any(far):
            far_m, far_s1, far_s2 = _far_moments(edges, nearest, far)
            mass[far], first[far], second[far] = far_m[far], far_s1[far], far_s2[far]
        self.mass_s = np.where(self.nonempty, np.maximum(mass, 0.0), 0.0)
        self.first_s, self.second_s = first, second
        usable = self.mass_s > 0.0
        centroid = first / np.where(usable, self.mass_s, 1.0)[:, None]
        if nearest is not None:
            bad = self.nonempty & ~(usable & np.all(np.isfinite(centroid), axis=1))
            centroid[bad] = nearest[bad]
        centroid[~self.nonempty] = np.nan
        self.centroid_w = _keep_inside(edges, centroid)

    def mass(self) -> np.ndarray:
        """Probability mass per cell, shape (n,)."""
        return self.mass_s * np.exp(self.log_scale)

    def centroid(self) -> np.ndarray:
        """Centroid per cell in world coordinates (m), shape (n, 2); NaN for empty cells."""
        return self.means + np.einsum("nij,nj->ni", self.chol, self.centroid_w)

    def cost(self, positions: np.ndarray) -> np.ndarray:
        """int_cell ||q - p||^2 phi(q) dq per cell (m^2), shape (n,)."""
        rel = positions - self.means
        l00, l10, l11 = self.chol[:, 0, 0], self.chol[:, 1, 0], self.chol[:, 1, 1]
        px = rel[:, 0] / l00
        pw = np.stack([px, (rel[:, 1] - l10 * px) / l11], axis=1)
        outer = pw[:, :, None] * self.first_s[:, None, :]
        centred = self.second_s - outer - outer.transpose(0, 2, 1)
        centred = centred + pw[:, :, None] * pw[:, None, :] * self.mass_s[:, None, None]
        metric = np.einsum("nki,nkj->nij", self.chol, self.chol)
        cost = np.einsum("nij,nij->n", metric, centred) * np.exp(self.log_scale)
        return np.where(self.nonempty, np.maximum(cost, 0.0), 0.0)


def gaussian_mass_centroids(cells: list[np.ndarray], mean, cov) -> tuple[np.ndarray, np.ndarray]:
    """Gaussian probability mass and centroid of many convex polygons at once.

    Parameters
    ----------
    cells : list of ndarray, each shape (k_i, 2)
        Convex polygons (m), counter-clockwise (clockwise ones are reversed); ``k_i`` may be 0.
    mean : array_like, shape (2,) or (n, 2)
        Mean of the density (m), shared or one per cell.
    cov : array_like, shape (2, 2) or (n, 2, 2)
        Symmetric positive semidefinite covariance (m^2), shared or one per cell; regularized by
        ``COV_REGULARIZATION * trace * I``.

    Returns
    -------
    masses : ndarray, shape (n,)
        Probability mass of each cell (0.0 for an empty cell; underflows to 0.0 beyond ~38 sigma).
    centroids : ndarray, shape (n, 2)
        First moment over mass (m). Always finite and inside the cell for a non-empty cell; tends
        to the cell point closest to the mean in the Mahalanobis metric when the mass underflows,
        and is that point for a zero-area cell. NaN only for an empty cell.

    Raises
    ------
    ValueError
        Malformed or non-finite polygons, means or covariances, or a covariance that is not
        symmetric positive semidefinite with positive trace.

    Examples
    --------
    >>> square = np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]])
    >>> masses, centroids = gaussian_mass_centroids([square, square + 1.0], [0.0, 0.0], np.eye(2))
    >>> np.round(masses, 6).tolist()
    [0.466065, 0.227767]
    """
    moments = _Moments(cells, mean, cov)
    return moments.mass(), moments.centroid()


def gaussian_mass_centroid(vertices, mean, cov) -> tuple[float, np.ndarray]:
    """Gaussian probability mass and centroid of one convex polygon.

    Parameters
    ----------
    vertices : array_like, shape (k, 2)
        Counter-clockwise convex polygon (m); ``k`` may be 0.
    mean : array_like, shape (2,)
        Mean of the density (m).
    cov : array_like, shape (2, 2)
        Symmetric positive semidefinite covariance (m^2).

    Returns
    -------
    mass : float
        Probability mass of the polygon under N(mean, cov).
    centroid : ndarray, shape (2,)
        First moment over mass (m); ``np.full(2, np.nan)`` only for an empty polygon. See
        :func:`gaussian_mass_centroids` for the behaviour far from the mean.

    Examples
    --------
    >>> mass, centroid = gaussian_mass_centroid([[0, 0], [1, 0], [1, 1], [0, 1]], [0, 0], np.eye(2))
    >>> round(mass, 10), np.round(centroid, 6).tolist()
    (0.1165162357, [0.459862, 0.459862])
    """
    if np.shape(mean) != (2,) or np.shape(cov) != (2, 2):
        raise ValueError("mean must have shape (2,) and cov shape (2, 2)")
    masses, centroids = gaussian_mass_centroids([vertices], mean, cov)
    return float(masses[0]), centroids[0]


def cell_costs(cells: list[np.ndarray], positions, mean, cov) -> np.ndarray:
    """Per-cell coverage cost ``int_{A_i} ||q - p_i||^2 phi(q) dq`` (m^2).

    Parameters
    ----------
    cells : list of ndarray, each shape (k_i, 2)
        Convex polygons (m), as in :func:`gaussian_mass_centroids`.
    positions : array_like, shape (n, 2)
        Agent positions p_i (m), one per cell.
    mean : array_like, shape (2,) or (n, 2)
        Mean of the density (m).
    cov : array_like, shape (2, 2) or (n, 2, 2)
        Covariance (m^2).

    Returns
    -------
    ndarray, shape (n,)
        Costs, >= 0; 0.0 for an empty cell.
    """
    moments = _Moments(cells, mean, cov)
    p = np.asarray(positions, dtype=float)
    if p.shape != (len(moments.means), 2) or not np.all(np.isfinite(p)):
        raise ValueError(f"positions must be finite with shape ({len(moments.means)}, 2)")
    return moments.cost(p)


def configuration_cost(positions, bounds, mean, cov) -> float:
    """Configuration cost H (paper eq. 5): ``int_Q min_i ||q - p_i||^2 phi(q) dq`` (m^2).

    Evaluated exactly as the sum of :func:`cell_costs` over the agents' plain Voronoi cells
    clipped to the arena.

    Parameters
    ----------
    positions : array_like, shape (n, 2)
        Agent positions (m), n >= 1.
    bounds : sequence of 4 floats
        Arena (xmin, ymin, xmax, ymax) (m).
    mean : array_like, shape (2,)
        Mean of the target density (m).
    cov : array_like, shape (2, 2)
        Covariance of the target density (m^2).

    Returns
    -------
    float
        H >= 0.
    """
    from oavc import geometry

    p = np.asarray(positions, dtype=float)
    if p.ndim != 2 or p.shape[1] != 2 or len(p) == 0:
        raise ValueError(f"positions must have shape (n, 2) with n >= 1, got {p.shape}")
    cells = geometry.cells(p, np.zeros((0, 3)), bounds, kind="voronoi")
    return float(np.sum(cell_costs(cells, p, mean, cov)))
