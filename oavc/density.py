"""Gaussian mass, centroid and second moment of convex polygons, and the configuration cost.

Everything is computed in whitened coordinates: with the Cholesky factor ``cov = L L^T`` the map
``w = L^{-1} (q - mean)`` sends the cell to a convex polygon and the density to the standard
normal ``phi(w) = exp(-|w|^2 / 2) / (2 pi)``. All cells are processed at once, their vertices
padded to a common count ``K`` (the padding repeats the first vertex, so padded edges have zero
length and contribute nothing). Every moment is a sum over edges; per edge, with ``u`` the unit
direction, ``h`` the signed distance from the mean to the edge line (> 0 on the inside side) and
``t`` the position along the line measured from the foot of the perpendicular:

* first moment by the divergence theorem, ``int_A w phi = -oint phi n ds``;
* second moment from ``int_A w_i w_j phi = delta_ij M - oint w_j phi n_i ds``.

Two ways to get the mass and the edge integrals, chosen per cell by the whitened distance ``s``
from the mean to the cell (the Mahalanobis distance):

* ``s <= FAR_DISTANCE`` (closed form, exact to rounding). Mass by a signed triangle fan from the
  mean, ``M = [winding] - sum_edges sign * (T(h, t_b / h) - T(h, t_a / h))`` with Owen's T
  function; edge integrals of ``phi`` with erfc.
* ``s > FAR_DISTANCE`` (scaled, robust where the closed form cancels or underflows). The field
  ``F = -w phi(w) / |w|^2`` has divergence ``phi`` away from the mean, which lies outside the
  cell, so ``M = -sum_edges h int_edge phi / |w|^2 ds`` with no winding term and no cancellation
  beyond a factor of about ``1 / (s * width)``. The factor ``exp(-s^2 / 2)`` is taken out and the
  bounded edge integrals are done by Gauss-Legendre on each side of the foot: in ``t`` for pieces
  starting within 3 of the foot, else in ``v = sqrt((t^2 - t_0^2) / 2)`` (which turns the
  Gaussian decay along the edge into ``exp(-v^2)``), truncated where ``exp(-v^2) < 4e-18``.
  Measured relative error of the edge integrals <= 2e-12. The centroid is computed from the
  scaled moments, so it stays finite and inside the cell and tends to the Mahalanobis-closest
  point when the mass underflows (beyond about 38 sigma).

Near-singular covariances are regularized: ``cov + COV_REGULARIZATION * trace(cov) * I``.
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import numpy as np
from scipy.special import erfc, owens_t

from oavc import density_kernels
from oavc.validation import check_bounds

__all__ = [
    "COV_REGULARIZATION",
    "FAR_DISTANCE",
    "cell_costs",
    "configuration_cost",
    "flat_mass_centroids",
    "gaussian_mass_centroid",
    "gaussian_mass_centroids",
]

#: Relative floor added to the covariance, ``cov + eps * trace(cov) * I`` (dimensionless).
COV_REGULARIZATION = 1e-12
#: Mahalanobis radius beyond which the density is treated as 0 by configuration_cost:
#: exp(-40^2 / 2) = exp(-800) ~ 1e-348 (times any normalization and squared distance of a
#: testbed arena, still below the smallest double, 5e-324).
NEGLIGIBLE_SIGMAS = 40.0
#: Whitened distance (sigma) from the mean to a cell beyond which the scaled path is used.
FAR_DISTANCE = 5.0

_TWO_PI = 2.0 * np.pi
_SQRT_HALF = np.sqrt(0.5)
_INV_SQRT_2PI = 1.0 / np.sqrt(2.0 * np.pi)
_NODES, _WEIGHTS = np.polynomial.legendre.leggauss(20)
_NODES = 0.5 * (_NODES + 1.0)
_WEIGHTS = 0.5 * _WEIGHTS
_HALF_WEIGHTS = 0.5 * _WEIGHTS
_N_NODES = len(_NODES)
#: Far path: (t0^2, B, C, log_pref) -> (t^2, B + 2 C x, log_pref - x (B + C x) / 2) at the nodes.
_NODE_MAP = np.block(
    [
        [np.ones(_N_NODES), np.zeros(_N_NODES), np.zeros(_N_NODES)],
        [_NODES, np.ones(_N_NODES), -0.5 * _NODES],
        [_NODES**2, 2.0 * _NODES, -0.5 * _NODES**2],
        [np.zeros(_N_NODES), np.zeros(_N_NODES), np.ones(_N_NODES)],
    ]
)
#: Far path: pieces starting closer than this to the foot (sigma) integrate in t, others in v.
_LINEAR_BELOW = 3.0
#: Far path: the Gaussian decay along an edge is cut at exp(-_DECAY_CUT) (about 4e-18).
_DECAY_CUT = 40.0


# ----------------------------------------------------------------------------------------------
# input handling
# ----------------------------------------------------------------------------------------------


def _as_means(mean, n: int) -> np.ndarray:
    """Validate ``mean`` of shape (2,) or (n, 2); return it as (1, 2) or (n, 2)."""
    m = np.asarray(mean, dtype=float)
    if m.shape == (2,):
        m = m[None]
    elif m.shape != (n, 2):
        raise ValueError(f"mean must have shape (2,) or ({n}, 2), got {m.shape}")
    if not np.isfinite(m).all():
        raise ValueError("mean contains non-finite values")
    return m


def _cov_error(c00, c01, c10, c11, xp) -> str | None:
    """First reason why covariance entries (floats, or arrays with ``xp = np``) are invalid."""
    trace = c00 + c11
    off = 0.5 * (c01 + c10)
    if xp.any(abs(c01 - c10) > 1e-9 * abs(trace)):
        return "cov must be symmetric"
    if xp.any((trace <= 0.0) | (c00 < 0.0) | (c11 < 0.0)):
        return "cov must be positive semidefinite with a positive trace"
    if xp.any(c00 * c11 - off * off < -1e-9 * trace * trace):
        return "cov must be positive semidefinite"
    return None


def _as_cholesky(cov, n: int) -> tuple:
    """Validate a PSD ``cov`` (2, 2) or (n, 2, 2); regularize; return its Cholesky entries.

    Returns ``l00, l10, l11``, floats for a shared (2, 2) covariance, else arrays of shape (n,):
    ``cov + reg I = L L^T`` with L lower triangular.
    """
    c = np.asarray(cov, dtype=float)
    if c.shape == (2, 2):
        return _shared_cholesky(np.ascontiguousarray(c).tobytes())
    if c.shape == (n, 2, 2):
        if not np.isfinite(c).all():
            raise ValueError("cov contains non-finite values")
        entries = (c[:, 0, 0], c[:, 0, 1], c[:, 1, 0], c[:, 1, 1])
        error = _cov_error(*entries, xp=np)
    else:
        raise ValueError(f"cov must have shape (2, 2) or ({n}, 2, 2), got {c.shape}")
    if error:
        raise ValueError(error)
    return _cholesky(*entries, np.sqrt, np.maximum)


@functools.lru_cache(maxsize=16)
def _shared_cholesky(cov: bytes) -> tuple:
    """:func:`_as_cholesky` of one (2, 2) covariance given by its float64 bytes, remembered
    (the loop's covariance repeats from tick to tick; keyed by the bits, so -0.0 is not
    served 0.0's factors; raised errors are not remembered)."""
    entries = tuple(np.frombuffer(cov).tolist())
    if not all(map(math.isfinite, entries)):
        raise ValueError("cov contains non-finite values")
    error = _cov_error(*entries, xp=_Scalar)
    if error:
        raise ValueError(error)
    return _cholesky(*entries, math.sqrt, max)


def _cholesky(c00, c01, c10, c11, sqrt, maximum) -> tuple:
    """``l00, l10, l11`` of ``cov + reg I = L L^T`` (floats with math's, arrays with numpy's)."""
    reg = COV_REGULARIZATION * (c00 + c11)
    l00 = sqrt(c00 + reg)
    l10 = 0.5 * (c01 + c10) / l00
    d11 = c11 + reg
    l11 = sqrt(maximum(d11 - l10 * l10, COV_REGULARIZATION * d11))
    return l00, l10, l11


class _Scalar:
    """``any`` for plain Python booleans (the scalar twin of ``np.any`` in :func:`_cov_error`)."""

    @staticmethod
    def any(value: bool) -> bool:
        return bool(value)


def _padded_vertices(cells: list) -> tuple[np.ndarray, np.ndarray]:
    """All polygons as one (n, K + 1, 2) array, and the vertex counts (n,).

    Row ``i`` is ``v_0 .. v_{k-1}`` followed by copies of ``v_0``, so columns ``j, j + 1`` are
    edge ``j`` (padded edges have zero length). Empty cells repeat some other vertex.
    """
    arrays = [np.asarray(c, dtype=float) for c in cells]
    filled = []
    counts = np.zeros(len(arrays), dtype=np.intp)
    for i, x in enumerate(arrays):
        if x.size:
            if x.ndim != 2 or x.shape[1] != 2:
                raise ValueError(f"cells[{i}] must have shape (k, 2), got {x.shape}")
            counts[i] = len(x)
            filled.append(x)
    if not filled:
        return np.zeros((len(arrays), 2, 2)), counts
    verts = np.concatenate(filled) if len(filled) > 1 else filled[0]
    if not np.isfinite(verts).all():
        raise ValueError("cells contain non-finite coordinates")
    starts = (np.cumsum(counts) - counts)[:, None]
    j = np.arange(counts.max() + 1)
    index = np.where(j < counts[:, None], starts + j, starts)
    return verts[np.minimum(index, len(verts) - 1)], counts


def _reversed(padded: np.ndarray, counts: np.ndarray, flip: np.ndarray) -> np.ndarray:
    """Padded polygons with the vertex order of the ``flip`` rows reversed (first vertex kept)."""
    k = counts[:, None]
    j = np.arange(padded.shape[1])
    index = np.where(flip[:, None] & (j < k), (k - j) % np.maximum(k, 1), j)
    index = np.where(j < k, index, 0)
    return np.take_along_axis(padded, index[:, :, None], axis=1)


#: Rows of :attr:`_Edges.table`.
_T_A, _T_B, _H, _UY, _UX, _AX, _AY, _LENGTH = range(8)
#: Sign pattern turning (t_a, t_b) into the piece starts (t_a, -t_b) of the far path.
_SIDES = np.array([1.0, -1.0])


def _edge_table(padded: np.ndarray, means: np.ndarray, chol) -> tuple[np.ndarray, np.ndarray]:
    """The (8, n, K) edge table from padded world vertices (n, K + 1, 2), and per cell whether
    it is clockwise; one compiled pass (:func:`oavc.density_kernels.edge_table`)."""
    l00, l10, l11 = (np.atleast_1d(np.asarray(c, dtype=float)) for c in chol)
    return density_kernels.edge_table(
        np.ascontiguousarray(padded, dtype=float), np.ascontiguousarray(means), l00, l10, l11
    )


class _Edges:
    """Whitened edges of all cells in the padded (n, K) layout, and per-cell distances.

    ``table`` (8, n, K) stacks, per edge: ``t_a, t_b`` the end positions along the line from the
    foot of the perpendicular from the origin; ``h`` the signed distance from the origin to the
    line (> 0: origin on the inside side; +inf for padded edges); ``uy, ux`` the unit direction
    (0 for padded edges); ``ax, ay`` the start; ``length``. Per cell: ``dist2`` the squared
    distance from the origin (0 inside or on the boundary), ``inside``, ``boundary`` (origin on
    it), ``point`` (no edge of positive length), ``nonempty``.
    """

    def __init__(self, cells: list, means: np.ndarray, chol):
        padded, counts = _padded_vertices(cells)
        self.n = len(counts)
        self.nonempty = counts > 0
        table, clockwise = _edge_table(padded, means, chol)  # clockwise: twice the area < 0
        if clockwise.any():
            table, _ = _edge_table(_reversed(padded, counts, clockwise), means, chol)
        # padded / zero-length edges: h = +inf makes every edge formula give 0 for them
        t_a, t_b, h = table[_T_A], table[_T_B], table[_H]
        h[table[_LENGTH] == 0.0] = np.inf
        self.table = table
        t_c = np.maximum(t_a, np.minimum(t_b, 0.0))
        h_min = h.min(axis=1)
        dist2 = (h * h + t_c * t_c).min(axis=1)
        dist2[h_min >= 0.0] = 0.0
        self.inside = h_min > 0.0
        self.boundary = h_min == 0.0
        point = self.point = np.isinf(h_min)
        if point.any():  # no edge of positive length: all vertices coincide (or empty)
            self.inside[point] = False
            dist2[point] = table[_AX, point, 0] ** 2 + table[_AY, point, 0] ** 2
        self.dist2 = dist2

    def closest(self, qx: np.ndarray, qy: np.ndarray) -> np.ndarray:
        """Closest polygon point (n, 2) to one query point per cell (qx, qy of shape (n,))."""
        ux, uy, ax, ay, length = self.table[[_UX, _UY, _AX, _AY, _LENGTH]]
        rx, ry = ax - qx[:, None], ay - qy[:, None]
        t = np.clip(-(rx * ux + ry * uy), 0.0, length)
        px, py = rx + t * ux, ry + t * uy
        best = np.argmin(px * px + py * py, axis=1)[:, None]
        near_x = qx + np.take_along_axis(px, best, axis=1)[:, 0]
        near_y = qy + np.take_along_axis(py, best, axis=1)[:, 0]
        inside = ((ux * ry - uy * rx).max(axis=1) <= 0.0) & ~self.point
        return np.stack([np.where(inside, qx, near_x), np.where(inside, qy, near_y)], axis=1)

    def outside(self, points: np.ndarray) -> np.ndarray:
        """Per cell: is ``points`` (n, 2) strictly outside the (non-empty) polygon?"""
        ux, uy, ax, ay = self.table[_UX], self.table[_UY], self.table[_AX], self.table[_AY]
        side = ux * (points[:, 1:] - ay) - uy * (points[:, :1] - ax)
        return self.nonempty & (side.min(axis=1) < 0.0)


# ----------------------------------------------------------------------------------------------
# the edge integrals: one kernel for both layouts (the padded (r, K) table and the flat (E,) edges)
# ----------------------------------------------------------------------------------------------


def _near_edge_terms(ends: np.ndarray, h: np.ndarray):
    """Closed-form per-edge integrals, elementwise over the edges: mass term and erfc tails.

    Parameters
    ----------
    ends : ndarray, shape (2, ...)
        ``t_a, t_b`` of every edge (whitened).
    h : ndarray, shape (...)
        Signed distance from the origin to each edge line, nonzero; ``+inf`` for an edge that
        adds no mass term (padded, or a line through the origin, whose wedge has no area).

    Returns
    -------
    mass_term : ndarray, shape (...)
        ``T(|h|, t_a / h) - T(|h|, t_b / h)`` with Owen's T (odd in its second argument, so
        this is ``sign(h) (T(|h|, t_a / |h|) - T(|h|, t_b / |h|))``).
    tails, sigma : ndarray, shape (...)
        ``sigma = copysign(1 / sqrt(2), t_b)`` and ``tails = erfc(sigma t_a) - erfc(sigma t_b)``
        (the upper tail, no cancellation), so that ``g = int_edge phi ds = phi(h) (Phi(t_b) -
        Phi(t_a)) = sqrt(2) sigma tails exp(-h^2 / 2) / (2 sqrt(2 pi))``. Each caller forms
        ``g`` from these with its own order of the factors: that order fixes the rounding of
        the centroids (fast path) and of H (general path), kept as they were.
    """
    owen = owens_t(np.abs(h), ends / h)
    sigma = np.copysign(_SQRT_HALF, ends[1])
    tails = erfc(sigma * ends)
    return owen[0] - owen[1], tails[0] - tails[1], sigma


class _Pieces(NamedTuple):
    """Pieces of the far-path edge integrals and their scaled integrals (see :func:`_far_pieces`).

    ``edge`` flat index of each piece's edge in the edge layout, ``mirrored`` True for the
    pieces on the ``-t`` side of the foot; ``t0, t1, log_pref`` the piece and its scale;
    ``g, k`` the scaled integrals of ``phi`` and ``phi / |w|^2`` (times 2 pi).
    """

    edge: np.ndarray
    mirrored: np.ndarray
    t0: np.ndarray
    t1: np.ndarray
    log_pref: np.ndarray
    g: np.ndarray
    k: np.ndarray


def _far_pieces(ends: np.ndarray, h2: np.ndarray, dist2, usable=None) -> _Pieces:
    """Split every edge at the foot of the perpendicular and integrate the pieces, scaled.

    Piece ``[max(t_a, 0), max(t_b, 0)]`` and the mirrored ``[max(-t_b, 0), max(-t_a, 0)]``; a
    piece is kept when it is not empty and its scaled density stays above ``exp(-_DECAY_CUT)``.

    Parameters
    ----------
    ends : ndarray, shape (2, ...)
        ``t_a, t_b`` of every edge (whitened).
    h2 : ndarray, shape (...)
        Squared distances from the origin to the edge lines.
    dist2 : ndarray, broadcastable to (...)
        Squared whitened distance s^2 of each edge's cell (the scale ``exp(-s^2 / 2)``).
    usable : ndarray of bool, broadcastable to (...), optional
        Edges to integrate (default all).
    """
    t0 = ends * _SIDES.reshape((2,) + (1,) * (ends.ndim - 1))
    t1 = -t0[::-1]
    np.maximum(t0, 0.0, out=t0)
    np.maximum(t1, 0.0, out=t1)
    log_pref = 0.5 * (dist2 - h2 - t0 * t0)
    wanted = (t1 > t0) & (log_pref > -_DECAY_CUT)
    keep = np.flatnonzero(wanted if usable is None else wanted & usable)
    count = h2.size
    edge = keep % count
    t0, t1, log_pref = t0.ravel()[keep], t1.ravel()[keep], log_pref.ravel()[keep]
    g, k = _piece_integrals(t0, t1, h2.ravel()[edge], log_pref)
    return _Pieces(edge, keep >= count, t0, t1, log_pref, g, k)


# ----------------------------------------------------------------------------------------------
# closed-form moments (near path)
# ----------------------------------------------------------------------------------------------


def _near_moments(table: np.ndarray, winding: np.ndarray, second: bool):
    """Exact moments of N(0, I) over whitened cells (rows of the padded edge table).

    Parameters
    ----------
    table : ndarray, shape (8, r, K)
        Edge table of the rows (see :class:`_Edges`).
    winding : ndarray, shape (r,)
        1 where the origin is inside, 0 outside, the winding fraction on the boundary.
    second : bool
        Also compute the second moments.

    Returns
    -------
    mass (r,), first (r, 2), second (r, 2, 2) or None.

    ``M = winding - sum sign * (T(h, t_b / h) - T(h, t_a / h))`` (a line through the origin adds
    0), the first moment ``-sum n g`` with ``g = int_edge phi ds = phi(h) (Phi(t_b) - Phi(t_a))``
    and the outward normal ``n = (uy, -ux)``, the second from ``int_edge w phi ds = foot * g +
    u * (phi(a) - phi(b))``: one compiled pass (:func:`oavc.density_kernels.near_moments`, the
    operations of the numpy formulation kept in the tests).
    """
    density_kernels.special_functions()
    mass, first, moments = density_kernels.near_moments(
        np.ascontiguousarray(table), np.asarray(winding, dtype=float), second,
        _SQRT_HALF, 0.5 * _INV_SQRT_2PI / _SQRT_HALF, _TWO_PI,
    )  # fmt: skip
    return mass, first, moments if second else None


def _second_from_edges(table: np.ndarray, mass, g: np.ndarray, tphi: np.ndarray) -> np.ndarray:
    """S2 = M I - sum_edges n (foot g + u tphi)^T, n = (uy, -ux); (r, K) edges -> (r, 2, 2)."""
    t_a, ux, uy, ax, ay = table[_T_A], table[_UX], table[_UY], table[_AX], table[_AY]
    line_x = (ax - t_a * ux) * g + ux * tphi
    line_y = (ay - t_a * uy) * g + uy * tphi
    sums = np.stack([uy * line_x, uy * line_y, -ux * line_x, -ux * line_y]).sum(axis=2)
    out = mass[:, None, None] * np.eye(2) - sums.T.reshape(-1, 2, 2)
    return 0.5 * (out + out.transpose(0, 2, 1))


def _boundary_winding(edges: _Edges, rows: np.ndarray) -> np.ndarray:
    """Winding angle / 2 pi for cells whose boundary passes through the origin (0 if outside)."""
    ax, ay, ux, uy, length, h = edges.table[[_AX, _AY, _UX, _UY, _LENGTH, _H]][:, rows]
    bx, by = ax + length * ux, ay + length * uy
    angle = np.where(h != 0.0, np.arctan2(ax * by - ay * bx, ax * bx + ay * by), 0.0)
    outside = (h < 0.0).any(axis=1)
    return np.where(outside, 0.0, angle.sum(axis=1) / _TWO_PI)


# ----------------------------------------------------------------------------------------------
# scaled moments (far path)
# ----------------------------------------------------------------------------------------------


def _piece_integrals(t0, t1, h2, log_pref):
    """Scaled integrals over ``t`` in [t0, t1] (0 <= t0 < t1) of an edge at distance^2 h2.

    Returns ``(G, K)``: ``exp(log_pref) * int exp(-(t^2 - t0^2) / 2) * [1, 1 / (h2 + t^2)] dt``,
    shapes (P,). Gauss-Legendre in ``x`` in [0, 1] with ``t^2 = t0^2 + x (B + C x)``: pieces with
    ``t0 < _LINEAR_BELOW`` are linear in ``x`` (``t = t0 + L x``, cut at
    ``t^2 <= t0^2 + 2 _DECAY_CUT``), others linear in ``v = sqrt((t^2 - t0^2) / 2) = V x``.
    At the nodes, ``t^2``, ``dt/dx * 2 t = B + 2 C x`` and the exponent are linear in
    ``(t0^2, B, C, log_pref)``, so one matrix product gives all three.
    """
    t0_sq = t0 * t0
    span = np.minimum((t1 - t0) * (t1 + t0), 2.0 * _DECAY_CUT)  # t^2 - t0^2 at the end
    length = span / (np.sqrt(t0_sq + span) + t0)  # sqrt(t0^2 + span) - t0 without cancellation
    linear = t0 < _LINEAR_BELOW
    b = np.where(linear, 2.0 * t0 * length, 0.0)
    c = np.where(linear, length * length, span)
    nodes = np.stack([t0_sq, b, c, log_pref], axis=1) @ _NODE_MAP
    t_sq, slope, exponent = nodes[:, :_N_NODES], nodes[:, _N_NODES:-_N_NODES], nodes[:, -_N_NODES:]
    # dt/dx = (B + 2 C x) / (2 t); the decay exp(-(t^2 - t0^2) / 2) = exp(-x (B + C x) / 2)
    f = slope / np.sqrt(t_sq)
    f *= np.exp(exponent)
    return f @ _HALF_WEIGHTS, (f / (h2[:, None] + t_sq)) @ _HALF_WEIGHTS


def _far_moments(table: np.ndarray, dist2: np.ndarray, second: bool):
    """Scaled moments ``exp(s^2 / 2) * (M, S1, S2)`` of N(0, I) over cells beyond the switch.

    Parameters
    ----------
    table : ndarray, shape (8, r, K)
        Edge table of the rows (see :class:`_Edges`).
    dist2 : ndarray, shape (r,)
        Squared whitened distance s^2 from the origin to each cell (> 0).
    second : bool
        Also compute the second moments.

    Pieces whose scaled density stays below ``exp(-_DECAY_CUT)`` are skipped.
    """
    h = table[_H]
    r, k = h.shape
    pieces = _far_pieces(table[:2], h * h, dist2[:, None])
    edge, g, kk = pieces.edge, pieces.g, pieces.k
    row = edge // k
    h_p, uy_p, ux_p = table[_H : _UX + 1].reshape(3, -1)[:, edge]
    g *= 1.0 / _TWO_PI
    mass = np.bincount(row, -h_p * kk, minlength=r) / _TWO_PI
    first = np.stack(
        [np.bincount(row, -uy_p * g, minlength=r), np.bincount(row, ux_p * g, minlength=r)], 1
    )
    if not second:
        return mass, first, None
    # int |t| phi over the piece in closed form; the mirrored pieces run along -t
    t0, t1 = pieces.t0, pieces.t1
    tphi = np.exp(pieces.log_pref) * -np.expm1(-0.5 * (t1 - t0) * (t1 + t0)) / _TWO_PI
    tphi = np.where(pieces.mirrored, -tphi, tphi)
    g_edge = np.bincount(edge, g, minlength=r * k).reshape(r, k)
    tphi_edge = np.bincount(edge, tphi, minlength=r * k).reshape(r, k)
    return mass, first, _second_from_edges(table, mass, g_edge, tphi_edge)


# ----------------------------------------------------------------------------------------------
# all cells
# ----------------------------------------------------------------------------------------------


class _Moments:
    """Whitened moments per cell; ``exp(log_scale) * (mass_s, first_s, second_s)`` are true."""

    def __init__(self, cells, mean, cov, second: bool = False):
        if isinstance(cells, np.ndarray) and cells.ndim == 2:
            raise ValueError("cells must be a list of (k, 2) arrays, not a single array")
        cells = list(cells)
        n = len(cells)
        self.n = n
        self.means = _as_means(mean, n)
        self.chol = _as_cholesky(cov, n)
        edges = _Edges(cells, self.means, self.chol)
        self.nonempty = edges.nonempty
        far = edges.nonempty & (edges.dist2 > FAR_DISTANCE**2)
        near = edges.nonempty & ~far
        self.log_scale = np.where(far, -0.5 * edges.dist2, 0.0)
        mass, first = np.zeros(n), np.zeros((n, 2))
        second_s = np.zeros((n, 2, 2)) if second else None
        for rows in (near, far):
            count = np.count_nonzero(rows)
            if count == 0:
                continue
            index = slice(None) if count == n else np.flatnonzero(rows)
            table = edges.table[:, index]
            if rows is far:
                m, f, s = _far_moments(table, edges.dist2[index], second)
            else:
                winding = edges.inside[index].astype(float)
                if edges.boundary.any():
                    on = edges.boundary[index]
                    winding[on] = _boundary_winding(edges, np.flatnonzero(rows)[on])
                m, f, s = _near_moments(table, winding, second)
            mass[index], first[index] = m, f
            if second:
                second_s[index] = s
        self.mass_s = np.maximum(mass, 0.0)
        self.first_s, self.second_s = first, second_s
        self.centroid_w = self._centroids(edges)

    def _centroids(self, edges: _Edges) -> np.ndarray:
        """Whitened centroids (n, 2), finite and inside every non-empty cell; NaN for empty."""
        usable = self.mass_s > 0.0
        centroid = self.first_s / np.where(usable, self.mass_s, 1.0)[:, None]
        bad = self.nonempty & ~(usable & np.isfinite(centroid).all(axis=1))
        if bad.any():
            zeros = np.zeros(self.n)
            centroid[bad] = edges.closest(zeros, zeros)[bad]
        outside = edges.outside(centroid)
        if outside.any():
            moved = edges.closest(*np.nan_to_num(centroid).T)
            centroid[outside] = moved[outside]
        if not self.nonempty.all():
            centroid[~self.nonempty] = np.nan
        return centroid

    def mass(self) -> np.ndarray:
        """Probability mass per cell, shape (n,)."""
        return self.mass_s * np.exp(self.log_scale)

    def centroid(self) -> np.ndarray:
        """Centroid per cell in world coordinates (m), shape (n, 2); NaN for empty cells."""
        l00, l10, l11 = self.chol
        cx, cy = self.centroid_w[:, 0], self.centroid_w[:, 1]
        return self.means + np.stack([l00 * cx, l10 * cx + l11 * cy], axis=1)

    def cost(self, positions: np.ndarray) -> np.ndarray:
        """int_cell ||q - p||^2 phi(q) dq per cell (m^2), shape (n,)."""
        l00, l10, l11 = (np.broadcast_to(c, (self.n,)) for c in self.chol)
        rel = positions - self.means
        px = rel[:, 0] / l00
        pw = np.stack([px, (rel[:, 1] - l10 * px) / l11], axis=1)
        outer = pw[:, :, None] * self.first_s[:, None, :]
        centred = self.second_s - outer - outer.transpose(0, 2, 1)
        centred = centred + pw[:, :, None] * pw[:, None, :] * self.mass_s[:, None, None]
        # metric L^T L
        m00, m01, m11 = l00 * l00 + l10 * l10, l10 * l11, l11 * l11
        trace = m00 * centred[:, 0, 0] + 2.0 * m01 * centred[:, 0, 1] + m11 * centred[:, 1, 1]
        cost = trace * np.exp(self.log_scale)
        return np.where(self.nonempty, np.maximum(cost, 0.0), 0.0)


# ----------------------------------------------------------------------------------------------
# fast path for the planner tick: ordinary cells, edges in one flat complex array
# ----------------------------------------------------------------------------------------------


def _collapse_identical(values, n: int, shape: tuple):
    """``values[0]`` when ``values`` has shape ``(n,) + shape`` with all rows equal, else values.

    The loop passes per-agent means and covariances that are often all the same; the shared form
    is cheaper. Rows with NaN never compare equal, so bad input still reaches the validation.
    """
    array = np.asarray(values, dtype=float)
    if n > 1 and array.shape == (n,) + shape and (array == array[0]).all():
        return array[0]
    return array


class _FlatCells:
    """Non-empty polygons of at least 3 vertices, stacked: ``verts`` (E, 2), ``counts`` (c,).

    ``starts`` (c,), ``ends`` (c,) and ``lasts`` (c,) index each polygon's first, past-the-last
    and last vertex; edge ``e`` runs from vertex ``e`` to the next one around its polygon.
    """

    def __init__(self, verts: np.ndarray, starts, ends):
        self.verts = verts
        self.ends = np.array(ends)
        self.starts = np.array(starts)
        self.counts = self.ends - self.starts
        self.lasts = self.ends - 1

    @classmethod
    def stacked(cls, arrays: list[np.ndarray], counts: list[int]) -> _FlatCells:
        """The polygons ``arrays`` (each (k, 2)) with their vertex counts, stacked."""
        ends = np.cumsum(counts)
        verts = np.concatenate(arrays) if len(arrays) > 1 else arrays[0]
        return cls(verts, ends - counts, ends)


def _flat_cells(cells: list) -> tuple[_FlatCells | None, np.ndarray | None]:
    """Stack the cells; ``(None, None)`` unless every non-empty cell is a finite (k >= 3, 2) array.

    Also returns the indices of the non-empty cells, or None when all are non-empty.
    """
    arrays, counts, filled = [], [], []
    for i, cell in enumerate(cells):
        x = np.asarray(cell, dtype=float)
        if x.size == 0:
            continue
        if x.ndim != 2 or x.shape[1] != 2 or len(x) < 3:
            return None, None
        arrays.append(x)
        counts.append(len(x))
        filled.append(i)
    if not arrays:
        return None, None
    flat = _FlatCells.stacked(arrays, counts)
    if not np.isfinite(flat.verts).all():
        return None, None
    return flat, (None if len(filled) == len(cells) else np.array(filled))


def _flat_moments(flat: _FlatCells, means: np.ndarray, chol):
    """Masses (c,) and whitened centroids (c, 2) of the flat cells, or None if unusual.

    Unusual: a zero-length edge, a clockwise cell, an edge line through the mean, a mass that
    is not positive, a centroid that is not finite or outside its cell (the general path
    handles those). Cells beyond ``FAR_DISTANCE`` take the scaled path (their edge pieces of
    :func:`_far_pieces`), the others the closed form. Two compiled passes
    (:func:`oavc.density_kernels.flat_edges`, :func:`oavc.density_kernels.flat_moments`, the
    numpy formulation's operations, kept in the tests); the pieces' node map and
    Gauss-Legendre sums stay numpy products (OpenBLAS's order).
    """
    l00, l10, l11 = chol
    shared = isinstance(l00, float)
    if shared:
        l00, l10, l11 = np.array([l00]), np.array([l10]), np.array([l11])
    ok, start_w, u_conj, ends, h, inside, dist2, far, edge, rows, piece_h2 = (
        density_kernels.flat_edges(
            flat.verts, flat.starts, flat.ends, means, l00, l10, l11, shared,
            FAR_DISTANCE**2, _DECAY_CUT, _LINEAR_BELOW,
        )
    )  # fmt: skip
    if not ok:
        return None
    g = k = piece_h2
    if len(edge):
        f, f_k = density_kernels.far_node_values(rows @ _NODE_MAP, piece_h2, _N_NODES)
        g, k = f @ _HALF_WEIGHTS, f_k @ _HALF_WEIGHTS
    density_kernels.special_functions()
    ok, _, masses, centroid = density_kernels.flat_moments(
        flat.starts, flat.ends, start_w, u_conj, ends, h, inside, dist2, far, edge, g, k,
        _SQRT_HALF, 0.5 * _INV_SQRT_2PI, _TWO_PI,
    )  # fmt: skip
    return (masses, centroid) if ok else None


def _fast_mass_centroids(cells: list, mean, cov):
    """:func:`gaussian_mass_centroids` for ordinary cells, or None (use :class:`_Moments`).

    Ordinary: every non-empty cell has >= 3 vertices and no zero-length edge, is counter-clockwise,
    does not have the mean on its boundary, and gets a positive mass and an inside centroid.
    """
    n = len(cells)
    mean = _collapse_identical(mean, n, (2,))
    cov = _collapse_identical(cov, n, (2, 2))
    means, chol = _as_means(mean, n), _as_cholesky(cov, n)
    flat, filled = _flat_cells(cells)
    if flat is None:
        return None
    return _flat_mass_centroids(flat, filled, n, means, chol)


def _flat_mass_centroids(flat: _FlatCells, filled, n: int, means: np.ndarray, chol):
    """Masses (n,) and centroids (n, 2) of the stacked cells of agents ``filled`` (None: all
    ``n`` in order) under validated means and Cholesky factors, or None if unusual."""
    if filled is not None and len(means) > 1:
        means = means[filled]
    if filled is not None and isinstance(chol[0], np.ndarray):
        chol = tuple(c[filled] for c in chol)
    moments = _flat_moments(flat, means, chol)
    if moments is None:
        return None
    masses, centroid_w = moments
    centroids = _unwhitened(centroid_w, means, chol)
    if filled is None:
        return masses, centroids
    all_masses, all_centroids = np.zeros(n), np.full((n, 2), np.nan)
    all_masses[filled], all_centroids[filled] = masses, centroids
    return all_masses, all_centroids


def _unwhitened(centroid_w: np.ndarray, means: np.ndarray, chol) -> np.ndarray:
    """World points ``mean + L c`` (c, 2) from whitened points (c, 2)."""
    l00, l10, l11 = chol
    if isinstance(l00, float):
        return centroid_w @ np.array([[l00, l10], [0.0, l11]]) + means
    cx, cy = centroid_w[:, 0], centroid_w[:, 1]
    return means + np.stack([l00 * cx, l10 * cx + l11 * cy], axis=1)


# ----------------------------------------------------------------------------------------------
# public API
# ----------------------------------------------------------------------------------------------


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
    if isinstance(cells, np.ndarray) and cells.ndim == 2:
        raise ValueError("cells must be a list of (k, 2) arrays, not a single array")
    cells = list(cells)
    fast = _fast_mass_centroids(cells, mean, cov)
    if fast is not None:
        return fast
    moments = _Moments(cells, mean, cov)
    return moments.mass(), moments.centroid()


def flat_mass_centroids(flat, n: int, mean, cov) -> tuple[np.ndarray, np.ndarray]:
    """:func:`gaussian_mass_centroids` of cells already stacked in one vertex array.

    Same results as ``gaussian_mass_centroids(cells.vertices, mean, cov)`` for a
    :class:`oavc.geometry.CellSet` ``cells`` with ``cells.flat`` not None, without restacking.

    Parameters
    ----------
    flat : oavc.geometry.FlatVertices
        ``vertices`` (E, 2) counter-clockwise vertices (m) of the non-empty cells, cell after
        cell; ``starts``, ``ends`` the row range of each cell (each at least 3 rows); ``owners``
        the cell's index in ``0..n-1`` (distinct).
    n : int
        Number of cells in all (the empty ones are those not in ``owners``).
    mean : array_like, shape (2,) or (n, 2)
        Mean of the density (m), shared or one per cell.
    cov : array_like, shape (2, 2) or (n, 2, 2)
        Covariance (m^2), as in :func:`gaussian_mass_centroids`.

    Returns
    -------
    masses : ndarray, shape (n,)
        Probability mass of each cell (0.0 for an empty cell).
    centroids : ndarray, shape (n, 2)
        Centroids (m); NaN for an empty cell.

    Raises
    ------
    ValueError
        Malformed ``flat`` or invalid means or covariances.
    """
    verts = np.asarray(flat.vertices, dtype=float)
    starts, ends, owners = flat.starts, flat.ends, flat.owners
    if verts.ndim != 2 or verts.shape[1] != 2 or not (len(starts) == len(ends) == len(owners)):
        raise ValueError("flat must hold (E, 2) vertices and equally long starts, ends, owners")
    if not owners:
        raise ValueError("flat must list at least one cell")
    stacked = _FlatCells(verts, starts, ends)
    if stacked.counts.min() < 3 or stacked.starts.min() < 0 or stacked.lasts.max() >= len(verts):
        raise ValueError("flat cells must be row ranges of at least 3 vertices within vertices")
    filled = None
    if owners != list(range(n)):
        if len(set(owners)) != len(owners) or not all(0 <= i < n for i in owners):
            raise ValueError(f"flat owners must be distinct indices in 0..{n - 1}")
        filled = np.array(owners)
    fast, tried = None, bool(np.isfinite(verts).all())
    if tried:
        mean = _collapse_identical(mean, n, (2,))
        cov = _collapse_identical(cov, n, (2, 2))
        means, chol = _as_means(mean, n), _as_cholesky(cov, n)
        fast = _flat_mass_centroids(stacked, filled, n, means, chol)
    if fast is not None:
        return fast
    cells = [np.zeros((0, 2))] * n
    for owner, start, end in zip(owners, starts, ends, strict=True):
        cells[owner] = verts[start:end]
    if tried and _restacks_alike(starts, ends, owners, len(verts)):
        # gaussian_mass_centroids would stack the same rows again and fail the same way
        moments = _Moments(cells, mean, cov)
        return moments.mass(), moments.centroid()
    return gaussian_mass_centroids(cells, mean, cov)


def _restacks_alike(starts, ends, owners, rows: int) -> bool:
    """True when the cells' rows fill ``0..rows-1`` in ascending owner order, one cell after
    the other: restacking the cells (:func:`_flat_cells`) gives exactly these arrays."""
    return (
        starts[0] == 0
        and ends[-1] == rows
        and all(ends[c] == starts[c + 1] for c in range(len(starts) - 1))
        and all(owners[c] < owners[c + 1] for c in range(len(owners) - 1))
    )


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
    moments = _Moments(cells, mean, cov, second=True)
    p = np.asarray(positions, dtype=float)
    if p.shape != (moments.n, 2) or not np.isfinite(p).all():
        raise ValueError(f"positions must be finite with shape ({moments.n}, 2)")
    return moments.cost(p)


def configuration_cost(positions, bounds, mean, cov) -> float:
    """Configuration cost H (paper eq. 5): ``int_Q min_i ||q - p_i||^2 phi(q) dq`` (m^2).

    Evaluated exactly as the sum of :func:`cell_costs` over the agents' plain Voronoi cells
    clipped to the arena, computed only where the density is representable: an agent farther
    from the mean than the nearest agent plus ``2 x NEGLIGIBLE_SIGMAS`` standard deviations (the
    largest, of ``cov``) has a cell outside the disc of ``NEGLIGIBLE_SIGMAS`` sigma around the
    mean (every point of the disc is nearer to the nearest agent), where ``phi`` is below
    ``exp(-800)``, under double precision's smallest number even times the squared arena
    diagonal: its term is 0.0. Such cells are not built when that leaves out most of them
    (otherwise all are built in one batched pass, which is then cheaper).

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

    The loop calls this every planner tick with a shared mean and covariance: that case is
    computed in compiled kernels (:func:`_compiled_configuration_cost`) giving the same number
    to the last bit; anything else (per-agent means, bad input, a degenerate cell) takes the
    general path, :func:`_general_configuration_cost`.
    """
    p = np.asarray(positions, dtype=float)
    if p.ndim != 2 or p.shape[1] != 2 or len(p) == 0:
        raise ValueError(f"positions must have shape (n, 2) with n >= 1, got {p.shape}")
    centre, spread = np.asarray(mean, dtype=float), np.asarray(cov, dtype=float)
    if spread.shape == (2, 2) and np.isfinite(spread).all() and centre.shape == (2,):
        sigma = math.sqrt(max(float(np.linalg.eigvalsh(spread)[-1]), 0.0) + COV_REGULARIZATION)
        distance = np.hypot(p[:, 0] - centre[0], p[:, 1] - centre[1])
        near = distance <= distance.min() + 2.0 * NEGLIGIBLE_SIGMAS * sigma
        cost = _compiled_configuration_cost(p, bounds, centre, spread, near)
        if cost is not None:
            return cost
    else:  # malformed: cell_costs names the problem
        near = np.ones(len(p), dtype=bool)
    return _general_configuration_cost(p, bounds, mean, cov, near)


def _general_configuration_cost(p: np.ndarray, bounds, mean, cov, near: np.ndarray) -> float:
    """H from :func:`oavc.geometry.cells` and :func:`cell_costs` (the cells of ``near`` only,
    when that leaves out most of them; otherwise all in one batched pass, which is then cheaper).
    """
    from oavc import geometry

    if 2 * np.count_nonzero(near) > len(p):  # most cells needed: one batched pass is cheaper
        cells = geometry.cells(p, _no_obstacles(), bounds, kind="voronoi")
    else:
        agents = np.flatnonzero(near)
        cells = geometry.compute_cells(
            p, _no_obstacles(), bounds, kind="voronoi", agents=agents
        ).vertices
        p = p[agents]
    return float(np.sum(cell_costs(cells, p, mean, cov)))


def _compiled_configuration_cost(p, bounds, mean, cov, near) -> float | None:
    """H of :func:`_general_configuration_cost` (shared ``mean`` (2,) and ``cov`` (2, 2), the
    cells of the same agents) to the last bit, or None where that path must decide.

    The cells are :func:`oavc.geometry.compute_cells`'s for ``kind="voronoi"``
    (:func:`_voronoi_rows`: the rows of every pass in one compiled call, then geometry's own
    compiled intersection); the moments and the cost are
    :func:`oavc.density_kernels.cost_moments` and :func:`oavc.density_kernels.cost_total`,
    around the far path's piece integrals (:func:`_compiled_piece_integrals`, numpy's
    products). None for invalid input (the general path raises its message), all cells of more
    than about 141 agents (geometry's k-d tree candidates), the cases :func:`_voronoi_rows`
    declines, and the cells :func:`oavc.density_kernels.cost_moments` does not take.
    """
    from oavc import geometry

    n = len(p)
    p = np.ascontiguousarray(p)
    try:
        box = check_bounds(bounds)
        l00, l10, l11 = _as_cholesky(cov, n)
    except ValueError:
        return None
    if not (np.isfinite(p).all() and np.isfinite(mean).all()):
        return None
    if 2 * np.count_nonzero(near) <= n:
        agents = np.flatnonzero(near)  # geometry's listed agents: every site a candidate
    elif n * n <= geometry._DENSE_LIMIT:
        agents = geometry._index_range(n)  # all agents, every site a candidate
    else:
        return None  # geometry takes its candidates from k-d trees
    cells = _voronoi_rows(p, agents, box)
    if cells is None:
        return None
    own = p if len(agents) == n else p[agents]
    means = mean.reshape(1, 2)
    chol = (np.array([l00]), np.array([l10]), np.array([l11]))
    density_kernels.special_functions()
    ok, table, dist2, far_rows, mass, first, second, *pieces = density_kernels.cost_moments(
        *cells, own, means, *chol,
        _SQRT_HALF, 0.5 * _INV_SQRT_2PI / _SQRT_HALF, _TWO_PI,
    )  # fmt: skip
    if not ok:
        return None
    t0, t1, log_pref, h2, edge, mirrored = pieces
    g, k_int = _compiled_piece_integrals(t0, t1, h2, log_pref) if len(t0) else (t0, t0)
    return float(
        density_kernels.cost_total(
            table, far_rows, dist2, mass, first, second, edge, mirrored, t0, t1, log_pref,
            g, k_int, own, mean, l00, l10, l11, _TWO_PI,
        )
    )  # fmt: skip


def _compiled_piece_integrals(t0, t1, h2, log_pref):
    """:func:`_piece_integrals`'s numbers: its elementwise steps compiled
    (:func:`oavc.density_kernels.piece_node_terms`, :func:`~oavc.density_kernels.far_node_values`),
    its three matrix products left to numpy (OpenBLAS fixes their rounding)."""
    terms = density_kernels.piece_node_terms(t0, t1, log_pref, _LINEAR_BELOW, _DECAY_CUT)
    f, f_inverse = density_kernels.far_node_values(terms @ _NODE_MAP, h2, _N_NODES)
    return f @ _HALF_WEIGHTS, f_inverse @ _HALF_WEIGHTS


def _voronoi_rows(p, agents, box) -> tuple | None:
    """Sorted half-plane rows ``frames (b, C, 5)``, their ``lower`` ends and ``active`` flags
    (b, C) of the plain Voronoi cells of ``agents``, or None for the general path.

    :func:`oavc.geometry._certified_cells` with every site a candidate: per pass the rows of
    :func:`oavc.density_kernels.voronoi_frames`, cut by geometry's intersection; a cell not
    certified is cut again with more candidates (the rows of later passes padded with inactive
    ones). None where numpy's sort would decide an order (ties) or the cells would raise or be
    empty (see :func:`~oavc.density_kernels.voronoi_frames`).
    """
    from oavc import geometry

    n = len(p)
    tolerance = geometry._EDGE_TOLERANCE * max(box[2] - box[0], box[3] - box[1])
    rows = np.arange(len(agents))
    k = min(geometry._INITIAL_CANDIDATES, n)
    passes = []
    while rows.size:
        frames, bound, h, status = density_kernels.voronoi_frames(
            p, agents if rows.size == len(agents) else agents[rows], box,
            geometry._ARENA_SIGNS, geometry._ARENA_FRAMES, k, geometry.COINCIDENCE_TOLERANCE,
        )  # fmt: skip
        if status:
            return None
        active, lower, rho = geometry._intersect_halfplanes(frames, frames[..., 2], tolerance)
        certified = rho <= bound
        if k >= n and not certified.all():  # rho is NaN: left to the general path
            return None
        if certified.any():
            if not passes and certified.all():
                return frames, lower, active
            passes.append((rows[certified], frames[certified], lower[certified], active[certified]))
            redo = ~certified
            rows, h, rho = rows[redo], h[redo], rho[redo]
        needed = int(np.count_nonzero(h < rho[:, None], axis=1).max(initial=0))
        k = min(max(min(needed, 2 * k), k + 1), n)
    width = max(frames.shape[1] for _, frames, _, _ in passes)
    frames = np.zeros((len(agents), width, 5))
    lower = np.zeros((len(agents), width))
    active = np.zeros((len(agents), width), dtype=bool)
    for done, rows_frames, rows_lower, rows_active in passes:
        c = rows_frames.shape[1]
        frames[done, :c], lower[done, :c], active[done, :c] = rows_frames, rows_lower, rows_active
    return frames, lower, active


@functools.cache
def _no_obstacles():
    """The empty :class:`oavc.geometry.ObstacleSet` of H's plain Voronoi cells (built once)."""
    from oavc import geometry

    return geometry.ObstacleSet(np.zeros((0, 3)))
