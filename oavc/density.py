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


# ----------------------------------------------------------------------------------------------
# input handling
# ----------------------------------------------------------------------------------------------


def _as_polygon(vertices, index: int | None = None) -> np.ndarray:
    """Validate one polygon as a finite float (k, 2) array."""
    where = "vertices" if index is None else f"cells[{index}]"
    poly = np.asarray(vertices, dtype=float)
    if poly.size == 0:
        return np.zeros((0, 2))
    if poly.ndim != 2 or poly.shape[1] != 2:
        raise ValueError(f"{where} must have shape (k, 2), got {poly.shape}")
    if not np.all(np.isfinite(poly)):
        raise ValueError(f"{where} contains non-finite coordinates")
    return poly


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
    """All edges of all cells, whitened, flattened into one array per quantity."""

    def __init__(self, cells, means, chol):
        polys = [_as_polygon(c, i) for i, c in enumerate(cells)]
        n = len(polys)
        counts = np.fromiter((len(p) for p in polys), dtype=np.intp, count=n)
        self.n, self.counts = n, counts
        self.cell = np.repeat(np.arange(n), counts)
        total = int(counts.sum())
        if total == 0:
            self.a = self.b = np.zeros((0, 2))
            return
        q = np.concatenate(polys) - means[self.cell]
        l00, l10, l11 = (chol[self.cell, i, j] for i, j in ((0, 0), (1, 0), (1, 1)))
        wx = q[:, 0] / l00
        w = np.stack([wx, (q[:, 1] - l10 * wx) / l11], axis=1)
        starts = np.cumsum(counts) - counts
        nxt = np.arange(1, total + 1)
        nonempty = counts > 0
        nxt[(starts + counts - 1)[nonempty]] = starts[nonempty]
        self.a = w
        self.b = w[nxt]
        self._orient(starts)

    def _orient(self, starts):
        """Reverse clockwise cells so every polygon is counter-clockwise."""
        area2 = np.bincount(self.cell, _cross(self.a, self.b), minlength=self.n)
        clockwise = area2 < 0.0
        if np.any(clockwise[self.cell]):
            idx = np.arange(len(self.a))
            flip = clockwise[self.cell]
            local = idx - starts[self.cell]
            idx = np.where(flip, starts[self.cell] + self.counts[self.cell] - 1 - local, idx)
            w = self.a[idx]
            self.a = w
            nxt = np.arange(1, len(w) + 1)
            nonempty = self.counts > 0
            nxt[(starts + self.counts - 1)[nonempty]] = starts[nonempty]
            self.b = w[nxt]

    def sum(self, values: np.ndarray) -> np.ndarray:
        """Sum per-edge values (E,) or (E, d) into per-cell values (n,) or (n, d)."""
        if values.ndim == 1:
            return np.bincount(self.cell, values, minlength=self.n)
        return np.stack(
            [
                np.bincount(self.cell, values[:, j], minlength=self.n)
                for j in range(values.shape[1])
            ],
            axis=1,
        )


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


# ----------------------------------------------------------------------------------------------
# closed-form moments (near path)
# ----------------------------------------------------------------------------------------------


def _delta_ndtr(t_a: np.ndarray, t_b: np.ndarray) -> np.ndarray:
    """Phi(t_b) - Phi(t_a) for t_a <= t_b without cancellation in either tail."""
    ea, eb = erfc(t_a * _SQRT_HALF), erfc(t_b * _SQRT_HALF)
    na, nb = erfc(-t_a * _SQRT_HALF), erfc(-t_b * _SQRT_HALF)
    mixed = 1.0 - 0.5 * (eb + na)
    return np.where(t_a > 0.0, 0.5 * (ea - eb), np.where(t_b < 0.0, 0.5 * (nb - na), mixed))


def _near_moments(edges: _Edges):
    """Exact mass M (n,), first moment S1 (n, 2) and second moment S2 (n, 2, 2) of N(0, I)."""
    a, b = edges.a, edges.b
    e = b - a
    length = np.hypot(e[:, 0], e[:, 1])
    u = e / np.where(length > 0.0, length, 1.0)[:, None]
    t_a = np.einsum("ij,ij->i", a, u)
    t_b = np.einsum("ij,ij->i", b, u)
    h_signed = _cross(a, u)
    h = np.abs(h_signed)
    mass = _winding(edges, a, b, h_signed, length) - edges.sum(
        np.sign(h_signed) * _owen_dt(h, t_a, t_b)
    )
    g = np.exp(-0.5 * h * h) * _INV_SQRT_2PI * _delta_ndtr(t_a, t_b)
    normal = np.stack([u[:, 1], -u[:, 0]], axis=1)
    first = -edges.sum(normal * g[:, None])
    foot = a - t_a[:, None] * u
    phi_a = np.exp(-0.5 * np.einsum("ij,ij->i", a, a)) / _TWO_PI
    phi_b = np.exp(-0.5 * np.einsum("ij,ij->i", b, b)) / _TWO_PI
    line = foot * g[:, None] + u * (phi_a - phi_b)[:, None]
    flux = edges.sum((normal[:, :, None] * line[:, None, :]).reshape(-1, 4)).reshape(-1, 2, 2)
    second = mass[:, None, None] * np.eye(2) - flux
    return mass, first, 0.5 * (second + second.transpose(0, 2, 1))


def _owen_dt(h: np.ndarray, t_a: np.ndarray, t_b: np.ndarray) -> np.ndarray:
    """T(h, t_b / h) - T(h, t_a / h), zero where h == 0 (edge line through the origin)."""
    safe = np.where(h > 0.0, h, 1.0)
    ra = np.clip(t_a / safe, -1e300, 1e300)
    rb = np.clip(t_b / safe, -1e300, 1e300)
    return np.where(h > 0.0, owens_t(h, rb) - owens_t(h, ra), 0.0)


def _winding(edges: _Edges, a, b, h_signed, length) -> np.ndarray:
    """Winding number of each polygon about the origin (1 inside, 0 outside, angle/2pi on it)."""
    proper = length > 0.0
    right = edges.sum((h_signed < 0.0) & proper) > 0
    on_or_right = edges.sum((h_signed <= 0.0) & proper) > 0
    angle = np.where(h_signed != 0.0, np.arctan2(_cross(a, b), np.einsum("ij,ij->i", a, b)), 0.0)
    boundary = edges.sum(angle) / _TWO_PI
    degenerate = edges.sum(proper) == 0
    return np.where(right | degenerate, 0.0, np.where(on_or_right, boundary, 1.0))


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
    ratio_big = beta * beta > 100.0 * gamma
    rec = ~small & ~ratio_big
    series = ~small & ratio_big
    if np.any(small):
        b, g = beta[small][:, None], gamma[small][:, None]
        f = _R_WEIGHTS * np.exp(-_R_NODES * b - 0.5 * g * _R_NODES**2)
        out[small] = np.stack([(f * _R_NODES**k).sum(axis=1) for k in (1, 2, 3)], axis=1)
    if np.any(rec):
        out[rec] = _radial_recurrence(beta[rec], gamma[rec])
    if np.any(series):
        out[series] = _radial_series(beta[series], gamma[series])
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


def _radial_series(beta: np.ndarray, gamma: np.ndarray, terms: int = 8) -> np.ndarray:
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
        self.means = _as_means(mean, n)
        self.chol = _cholesky(_as_covs(cov, n))
        edges = _Edges(cells, self.means, self.chol)
        self.nonempty = edges.counts > 0
        nearest, _ = _closest_points(edges, np.zeros((n, 2)), self.nonempty)
        dist2 = np.einsum("ij,ij->i", nearest, nearest)
        far = self.nonempty & (dist2 > FAR_DISTANCE**2)
        mass, first, second = _near_moments(edges)
        if np.any(far):
            far_m, far_s1, far_s2 = _far_moments(edges, nearest, far)
            mass = np.where(far, far_m, mass)
            first = np.where(far[:, None], far_s1, first)
            second = np.where(far[:, None, None], far_s2, second)
        self.log_scale = np.where(far, -0.5 * dist2, 0.0)
        self.mass_s = np.where(self.nonempty, np.maximum(mass, 0.0), 0.0)
        self.first_s, self.second_s = first, second
        usable = self.mass_s > 0.0
        raw = np.where(
            usable[:, None], first / np.where(usable, self.mass_s, 1.0)[:, None], nearest
        )
        raw = np.where(np.isfinite(raw), raw, nearest)
        self.centroid_w, _ = _closest_points(edges, np.nan_to_num(raw), self.nonempty)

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
    [0.466065, 0.333507]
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
    (0.1165162909, [0.4599, 0.4599])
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
