"""Compiled kernels of :mod:`oavc.density`: the whitened edge table and the closed-form moments.

Each kernel does the operations of the numpy formulation it replaces (kept in
``tests/test_kernels.py`` as the reference), in the same order, so the results are the same to
the last bit: a row sum is numpy's pairwise sum (:func:`_row_sum`), Owen's T and erfc are
scipy's own functions (``scipy.special.cython_special``, the code behind the ufuncs), and the
exponentials, square roots and hypotenuses are the C library's, as numpy's are here.
:func:`special_functions` registers scipy's functions for the kernels; the density code calls
it before the first kernel call.
"""

from __future__ import annotations

import ctypes
import functools
import math

import numpy as np
from numba import njit, types

from oavc.geometry import _fma

#: Rows of the edge table (as ``oavc.density``).
_T_A, _T_B, _H, _UY, _UX, _AX, _AY, _LENGTH = range(8)

_owens_t = types.ExternalFunction(
    "oavc_owens_t", types.float64(types.float64, types.float64, types.intc)
)
_erfc = types.ExternalFunction("oavc_erfc", types.float64(types.float64, types.intc))


@functools.cache
def special_functions() -> bool:
    """Register scipy's Owen's T and erfc under the names the kernels call (once a process).

    The functions are scipy's exported C functions (``scipy.special.cython_special``), found by
    name and C signature (the real erfc is one of the fused variants).

    Raises
    ------
    RuntimeError
        scipy does not export them in the expected form.
    """
    import llvmlite.binding as llvm
    from scipy.special import cython_special

    get_name = ctypes.pythonapi.PyCapsule_GetName
    get_name.restype, get_name.argtypes = ctypes.c_char_p, [ctypes.py_object]
    get_pointer = ctypes.pythonapi.PyCapsule_GetPointer
    get_pointer.restype = ctypes.c_void_p
    get_pointer.argtypes = [ctypes.py_object, ctypes.c_char_p]
    wanted = {
        "oavc_owens_t": ("owens_t", b"double (double, double, int __pyx_skip_dispatch)"),
        "oavc_erfc": ("erfc", b"double (double, int __pyx_skip_dispatch)"),
    }
    for symbol, (function, signature) in wanted.items():
        for name, capsule in cython_special.__pyx_capi__.items():
            if name.removeprefix("__pyx_fuse_").lstrip("0123456789") == function and (
                get_name(capsule) == signature
            ):
                llvm.add_symbol(symbol, get_pointer(capsule, signature))
                break
        else:
            raise RuntimeError(f"scipy.special.cython_special exports no {function}{signature}")
    return True


@njit(cache=True)
def _pairwise(values, start, count):  # pragma: no cover - compiled
    """numpy's pairwise sum of ``values[start:start + count]``."""
    if count <= 128:
        return _pairwise_block(values, start, count)
    return _pairwise_long(values, start, count)


@njit(cache=True)
def _pairwise_block(values, start, count):  # pragma: no cover - compiled
    """numpy's pairwise sum of at most 128 values: in order below 8, else 8 running sums."""
    if count < 8:
        total = 0.0
        for i in range(count):
            total += values[start + i]
        return total
    r0, r1, r2, r3 = values[start], values[start + 1], values[start + 2], values[start + 3]
    r4, r5, r6, r7 = values[start + 4], values[start + 5], values[start + 6], values[start + 7]
    i = 8
    while i < count - count % 8:
        r0 += values[start + i]
        r1 += values[start + i + 1]
        r2 += values[start + i + 2]
        r3 += values[start + i + 3]
        r4 += values[start + i + 4]
        r5 += values[start + i + 5]
        r6 += values[start + i + 6]
        r7 += values[start + i + 7]
        i += 8
    total = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < count:
        total += values[start + i]
        i += 1
    return total


@njit(cache=True)
def _pairwise_long(values, start, count):  # pragma: no cover - compiled
    """More than 128 values: numpy halves the run (at a multiple of 8) and adds the halves'
    sums; the same tree, walked with an explicit stack (a recursive kernel did not load from
    numba's cache)."""
    starts, counts = np.empty(64, dtype=np.int64), np.empty(64, dtype=np.int64)
    stage, sums = np.zeros(64, dtype=np.int64), np.zeros(64)
    depth = 0
    starts[0], counts[0], stage[0] = start, count, 0
    result = 0.0
    while depth >= 0:
        s, c = starts[depth], counts[depth]
        if c <= 128:
            result = _pairwise_block(values, s, c)  # a leaf
            depth -= 1
        elif stage[depth] == 0:  # descend into the left half
            half = c // 2
            half -= half % 8
            stage[depth] = 1
            depth += 1
            starts[depth], counts[depth], stage[depth] = s, half, 0
            continue
        elif stage[depth] == 1:  # the left half is done: descend into the right half
            half = c // 2
            half -= half % 8
            sums[depth], stage[depth] = result, 2
            depth += 1
            starts[depth], counts[depth], stage[depth] = s + half, c - half, 0
            continue
        else:  # both halves done
            result = sums[depth] + result
            depth -= 1
        while depth >= 0 and stage[depth] == 2:  # finish the parents whose right half ended
            result = sums[depth] + result
            depth -= 1
    return result


@njit(cache=True)
def _row_sum(values):  # pragma: no cover - compiled
    """``values.sum()`` of one contiguous row, as numpy sums it."""
    return _pairwise(values, 0, values.shape[0])


@njit(cache=True, error_model="numpy")
def edge_table(padded, means, l00, l10, l11):  # pragma: no cover - compiled
    """The (8, n, K) edge table of :meth:`oavc.density._Edges._table` and the clockwise flags.

    ``padded (n, K + 1, 2)`` world vertices; ``means (1 or n, 2)``; ``l00, l10, l11`` the
    Cholesky entries, each (1,) shared or (n,). Clockwise: twice the signed area
    ``sum(length * h) < 0`` (before the zero-length edges get ``h = inf``).
    """
    n, k = padded.shape[0], padded.shape[1] - 1
    table = np.empty((8, n, k))
    clockwise = np.empty(n, dtype=np.bool_)
    wx, wy, area = np.empty(k + 1), np.empty(k + 1), np.empty(k)
    for i in range(n):
        s = i if means.shape[0] > 1 else 0
        c = i if l00.shape[0] > 1 else 0
        for j in range(k + 1):
            wx[j] = (padded[i, j, 0] - means[s, 0]) / l00[c]
            wy[j] = (padded[i, j, 1] - means[s, 1] - l10[c] * wx[j]) / l11[c]
        for j in range(k):
            ax, ay = wx[j], wy[j]
            ex, ey = wx[j + 1] - ax, wy[j + 1] - ay
            length = np.hypot(ex, ey)
            safe = length + (1.0 if length == 0.0 else 0.0)
            ux, uy = ex / safe, ey / safe
            t_a = ax * ux + ay * uy
            h = ax * uy - ay * ux
            table[_T_A, i, j], table[_T_B, i, j], table[_H, i, j] = t_a, t_a + length, h
            table[_UY, i, j], table[_UX, i, j] = uy, ux
            table[_AX, i, j], table[_AY, i, j], table[_LENGTH, i, j] = ax, ay, length
            area[j] = length * h
        clockwise[i] = _row_sum(area) < 0.0
    return table, clockwise


@njit(cache=True, error_model="numpy")
def near_moments(table, winding, second, sqrt_half, g_scale, two_pi):  # pragma: no cover - compiled
    """:func:`oavc.density._near_moments`: mass (r,), first (r, 2), second (r, 2, 2) moments.

    The constants are the numpy formulation's: ``sqrt(1/2)``, ``g_scale = 0.5 / sqrt(2 pi) /
    sqrt(1/2)`` and ``2 pi``; with ``second`` False the second moments are zeros.
    """
    r, k = table.shape[1], table.shape[2]
    mass = np.empty(r)
    first = np.empty((r, 2))
    moments = np.zeros((r, 2, 2))
    terms, g = np.empty(k), np.empty(k)
    flux_y, flux_x, phi_a = np.empty(k), np.empty(k), np.empty(k)
    sums = np.empty((4, k))
    for i in range(r):
        for j in range(k):
            h = table[_H, i, j]
            t_a, t_b = table[_T_A, i, j], table[_T_B, i, j]
            safe_h = np.inf if h == 0.0 else h
            scale = abs(safe_h)
            terms[j] = _owens_t(scale, t_a / safe_h, 0) - _owens_t(scale, t_b / safe_h, 0)
            sigma = math.copysign(sqrt_half, t_b)
            tails = _erfc(sigma * t_a, 0) - _erfc(sigma * t_b, 0)
            g[j] = np.exp(-0.5 * h * h) * g_scale * sigma * tails
            flux_y[j] = table[_UY, i, j] * g[j]
            flux_x[j] = table[_UX, i, j] * g[j]
            ax, ay = table[_AX, i, j], table[_AY, i, j]
            phi_a[j] = np.exp(-0.5 * (ax * ax + ay * ay)) / two_pi
        mass[i] = winding[i] + _row_sum(terms)
        first[i, 0] = _row_sum(flux_y) * -1.0
        first[i, 1] = _row_sum(flux_x) * 1.0
        if not second:
            continue
        for j in range(k):
            tphi = phi_a[j] - phi_a[(j + 1) % k]
            t_a, ux, uy = table[_T_A, i, j], table[_UX, i, j], table[_UY, i, j]
            line_x = (table[_AX, i, j] - t_a * ux) * g[j] + ux * tphi
            line_y = (table[_AY, i, j] - t_a * uy) * g[j] + uy * tphi
            sums[0, j], sums[1, j] = uy * line_x, uy * line_y
            sums[2, j], sums[3, j] = -ux * line_x, -ux * line_y
        o00 = mass[i] * 1.0 - _row_sum(sums[0])
        o01 = mass[i] * 0.0 - _row_sum(sums[1])
        o10 = mass[i] * 0.0 - _row_sum(sums[2])
        o11 = mass[i] * 1.0 - _row_sum(sums[3])
        moments[i, 0, 0], moments[i, 1, 1] = 0.5 * (o00 + o00), 0.5 * (o11 + o11)
        moments[i, 0, 1], moments[i, 1, 0] = 0.5 * (o01 + o10), 0.5 * (o10 + o01)
    return mass, first, moments


# ----------------------------------------------------------------------------------------------
# configuration cost H: the rows of the plain Voronoi cells, then the moments and the per-cell
# cost in two passes around the far path's Gauss-Legendre products (left to numpy: OpenBLAS
# fixes their rounding)
# ----------------------------------------------------------------------------------------------


@njit(cache=True, error_model="numpy")
def voronoi_frames(p, agents, box, arena_signs, arena_frames, k, tolerance):  # pragma: no cover
    """One pass of :func:`oavc.geometry._certified_cells` for H's plain Voronoi cells, up to the
    intersection: the rows of ``agents`` sorted by normal angle.

    The operations of ``geometry._candidate_table`` (every agent a site, ``kind="voronoi"``, no
    obstacles: ``dist = sqrt(dx^2 + dy^2)``, ``h = dist * 0.5 - 0.0``), of the arena offsets
    ``p @ arena_signs + sides`` (products by 0 and +-1 are exact, so the sum is BLAS's), of
    ``geometry._frame_rows`` for the ``k`` candidates of smallest ``h`` (all ``n`` sites when
    ``k >= n``) and of its angle sort. ``box`` is (xmin, ymin, xmax, ymax).

    Returns frames (b, 4 + k, 5) sorted, bound (b,) (the (k + 1)-th smallest h, inf if none),
    h (b, n) and a status: 0 done; 1 the order is numpy's to decide (two rows of equal angle,
    or a tie in h at the k-th candidate); 2 the general path's case (two agents within
    ``tolerance``, an agent outside or on the arena boundary).
    """
    b, n = agents.shape[0], p.shape[0]
    c = 4 + k
    sides = np.array([box[2] - 0.0, box[3] - 0.0, -box[0] - 0.0, -box[1] - 0.0])
    frames, h, bound = np.empty((b, c, 5)), np.empty((b, n)), np.full(b, np.inf)
    unsorted, angles, dist = np.empty((c, 5)), np.empty(c), np.empty(n)
    columns, order, best = np.arange(n), np.empty(c, dtype=np.int64), np.empty(k + 1)
    status = 0
    for r in range(b):
        i = agents[r]
        px, py = p[i, 0], p[i, 1]
        for j in range(n):
            dx, dy = p[j, 0] - px, p[j, 1] - py
            d = math.sqrt(dx * dx + dy * dy)
            if j == i:
                d = np.inf
            elif d <= tolerance:
                status = 2
            value = d * 0.5
            value -= 0.0
            h[r, j], dist[j] = value, d
        for row in range(4):
            offset = (py * arena_signs[1, row] + (px * arena_signs[0, row] + 0.0)) + sides[row]
            if not offset > 0.0:
                status = 2
            unsorted[row] = arena_frames[row]
            unsorted[row, 2] = offset
        if k < n:
            _smallest(h[r], k + 1, best, columns)
            bound[r] = best[k]
            if best[k - 1] == best[k]:
                status = max(status, 1)
        for q in range(k):
            j = columns[q]
            n_x, n_y = (p[j, 0] - px) / dist[j], (p[j, 1] - py) / dist[j]
            row = 4 + q
            # geometry's frame from numpy's matmul (fused multiply-adds from +0; the products by
            # 0 and +-1 are exact, so unfused they round the same)
            unsorted[row, 0] = n_y * 0.0 + (n_x * 1.0 + 0.0)
            unsorted[row, 1] = n_y * 1.0 + (n_x * 0.0 + 0.0)
            unsorted[row, 2] = h[r, j] if h[r, j] < np.inf else 1.0
            unsorted[row, 3] = n_y * -1.0 + (n_x * 0.0 + 0.0)
            unsorted[row, 4] = n_y * 0.0 + (n_x * 1.0 + 0.0)
        for row in range(c):  # insertion sort by angle
            angles[row] = math.atan2(unsorted[row, 1], unsorted[row, 0])
            q = row
            while q > 0 and angles[order[q - 1]] > angles[row]:
                order[q] = order[q - 1]
                q -= 1
            order[q] = row
            q -= 1
            while q >= 0 and angles[order[q]] == angles[row]:  # numpy's order of equals is its own
                if _real_row(unsorted, row) and _real_row(unsorted, order[q]):
                    status = max(status, 1)
                q -= 1
        for q in range(c):
            frames[r, q] = unsorted[order[q]]
    return frames, bound, h, status


@njit(cache=True)
def _smallest(values, count, best, where):  # pragma: no cover - compiled
    """The ``count`` smallest of ``values`` in ascending order into ``best[:count]`` and their
    indices into ``where[:count]`` (one pass, each kept entry found by insertion)."""
    kept = 0
    for j in range(values.size):
        value = values[j]
        if kept == count:
            if not value < best[count - 1]:
                continue
            q = count - 1
        else:
            q = kept
            kept += 1
        while q > 0 and best[q - 1] > value:
            best[q], where[q] = best[q - 1], where[q - 1]
            q -= 1
        best[q], where[q] = value, j


@njit(cache=True)
def _real_row(frames, row):  # pragma: no cover - compiled
    """A row with a normal (not the agent's own, which bounds nothing and is never an edge,
    so its place in the order changes no cell)."""
    return frames[row, 0] != 0.0 or frames[row, 1] != 0.0


@njit(cache=True, error_model="numpy")
def cost_moments(
    frames, lower, active, p, means, l00, l10, l11, sqrt_half, g_scale, two_pi
):  # pragma: no cover - compiled
    """First pass of H: the cells, their edge table, the closed-form moments and the far pieces.

    ``frames, lower, active`` (b, C) are the sorted rows of the cells' half-planes and their
    intersection (:func:`oavc.geometry._intersect_halfplanes`), ``p (b, 2)`` the agents. The
    vertices are ``geometry._emit_kernel``'s, padded as :func:`oavc.density._padded_vertices`
    pads them; the edge table, the distances and the near/far split are
    :class:`oavc.density._Edges`'s; near rows get :func:`near_moments`, far rows the pieces of
    :func:`oavc.density._far_pieces` (side, then row, then edge), whose integrals the caller
    takes with numpy. ``ok`` is False for what this pass leaves to the general path: a cell of
    fewer than 3 vertices, a clockwise one, the mean on a cell boundary, an edge-less cell.

    Returns ok, table (8, b, K), dist2 (b,), far row indices (r,), mass (b,), first (b, 2),
    second (b, 2, 2) (near rows filled), and per piece t0, t1, log_pref, h2, edge (index into
    the far rows' (r, K) edges), mirrored.
    """
    b, c = active.shape
    counts = np.zeros(b, dtype=np.int64)
    for i in range(b):
        for k in range(c):
            counts[i] += active[i, k]
    width = counts.max()
    padded = np.empty((b, width + 1, 2))
    for i in range(b):
        row = 0
        for k in range(c):
            if active[i, k]:
                n_x, n_y, offset = frames[i, k, 0], frames[i, k, 1], frames[i, k, 2]
                padded[i, row, 0] = (n_x * offset + lower[i, k] * frames[i, k, 3]) + p[i, 0]
                padded[i, row, 1] = (n_y * offset + lower[i, k] * frames[i, k, 4]) + p[i, 1]
                row += 1
        for j in range(row, width + 1):
            padded[i, j, 0], padded[i, j, 1] = padded[i, 0, 0], padded[i, 0, 1]
    table, clockwise = edge_table(padded, means, l00, l10, l11)
    dist2, mass = np.zeros(b), np.zeros(b)
    first, second = np.zeros((b, 2)), np.zeros((b, 2, 2))
    ok = counts.min() >= 3 and not clockwise.any()
    inside = np.zeros(b, dtype=np.bool_)
    far = np.zeros(b, dtype=np.bool_)
    for i in range(b):
        h_min, nearest = np.inf, np.inf
        for j in range(width):
            if table[_LENGTH, i, j] == 0.0:
                table[_H, i, j] = np.inf
            h, t_a, t_b = table[_H, i, j], table[_T_A, i, j], table[_T_B, i, j]
            t_c = max(t_a, min(t_b, 0.0))
            h_min = min(h_min, h)
            nearest = min(nearest, h * h + t_c * t_c)
        ok = ok and h_min != 0.0 and h_min != np.inf
        inside[i] = h_min > 0.0
        dist2[i] = 0.0 if h_min >= 0.0 else nearest
        far[i] = dist2[i] > 25.0
    far_rows, near_rows = np.flatnonzero(far), np.flatnonzero(~far)
    if ok and near_rows.size:
        near_table = np.empty((8, near_rows.size, width))
        for r in range(near_rows.size):
            near_table[:, r, :] = table[:, near_rows[r], :]
        winding = inside[near_rows].astype(np.float64)
        m, f, s = near_moments(near_table, winding, True, sqrt_half, g_scale, two_pi)
        for r in range(near_rows.size):
            i = near_rows[r]
            mass[i], first[i], second[i] = m[r], f[r], s[r]
    t0, t1, log_pref, h2, edge, mirrored = _far_piece_list(table, far_rows, dist2)
    return ok, table, dist2, far_rows, mass, first, second, t0, t1, log_pref, h2, edge, mirrored


@njit(cache=True, error_model="numpy")
def _far_piece_list(table, far_rows, dist2):  # pragma: no cover - compiled
    """The pieces of :func:`oavc.density._far_pieces` for the far rows of ``table``, in its order
    (``t0 = max(+-t, 0)`` ends, ``log_pref = 0.5 (s^2 - h^2 - t0^2)``, kept above -40)."""
    r, width = far_rows.size, table.shape[2]
    total = 2 * r * width
    t0, t1, log_pref = np.empty(total), np.empty(total), np.empty(total)
    h2, edge = np.empty(total), np.empty(total, dtype=np.int64)
    mirrored = np.empty(total, dtype=np.bool_)
    count = 0
    for side in range(2):
        for rr in range(r):
            i = far_rows[rr]
            for j in range(width):
                t_a, t_b, h = table[_T_A, i, j], table[_T_B, i, j], table[_H, i, j]
                if side == 0:
                    start, end = _maximum_zero(t_a * 1.0), _maximum_zero(-(t_b * -1.0))
                else:
                    start, end = _maximum_zero(t_b * -1.0), _maximum_zero(-(t_a * 1.0))
                square = h * h
                scale = 0.5 * (dist2[i] - square - start * start)
                if end > start and scale > -40.0:
                    t0[count], t1[count], log_pref[count] = start, end, scale
                    h2[count], edge[count], mirrored[count] = square, rr * width + j, side == 1
                    count += 1
    return (t0[:count], t1[:count], log_pref[:count], h2[:count], edge[:count], mirrored[:count])


@njit(cache=True, error_model="numpy")
def piece_node_terms(t0, t1, log_pref, linear_below, decay_cut):  # pragma: no cover - compiled
    """The (P, 4) rows ``t0^2, B, C, log_pref`` of :func:`oavc.density._piece_integrals`, in its
    operations (``span``, ``length`` and the linear/v choice per piece), for its node product."""
    rows = np.empty((t0.size, 4))
    for q in range(t0.size):
        start = t0[q]
        t0_sq = start * start
        span = (t1[q] - start) * (t1[q] + start)
        span = span if span < 2.0 * decay_cut or span != span else 2.0 * decay_cut  # np.minimum
        length = span / (math.sqrt(t0_sq + span) + start)
        linear = start < linear_below
        rows[q, 0] = t0_sq
        rows[q, 1] = 2.0 * start * length if linear else 0.0
        rows[q, 2] = length * length if linear else span
        rows[q, 3] = log_pref[q]
    return rows


@njit(cache=True, error_model="numpy")
def cost_total(
    table,
    far_rows,
    dist2,
    mass,
    first,
    second,
    edge,
    mirrored,
    t0,
    t1,
    log_pref,
    g,
    k,
    p,
    means,
    l00,
    l10,
    l11,
    two_pi,
):  # pragma: no cover - compiled
    """Second pass of H: the far rows' moments from the piece integrals ``g, k``
    (:func:`oavc.density._far_moments`), then :meth:`oavc.density._Moments.cost` per cell and
    the cells' sum (numpy's pairwise sum, as ``np.sum``)."""
    b, width = table.shape[1], table.shape[2]
    r = far_rows.size
    scale_g = 1.0 / two_pi
    far_mass, flux_y, flux_x = np.zeros(r), np.zeros(r), np.zeros(r)
    g_edge, tphi_edge = np.zeros(r * width), np.zeros(r * width)
    for q in range(edge.size):
        e = edge[q]
        row = e // width
        i = far_rows[row]
        j = e - row * width
        g_q = g[q] * scale_g
        far_mass[row] += -table[_H, i, j] * k[q]
        flux_y[row] += -table[_UY, i, j] * g_q
        flux_x[row] += table[_UX, i, j] * g_q
        tphi = np.exp(log_pref[q]) * -np.expm1(-0.5 * (t1[q] - t0[q]) * (t1[q] + t0[q])) / two_pi
        g_edge[e] += g_q
        tphi_edge[e] += -tphi if mirrored[q] else tphi
    sums = np.empty((4, width))
    log_scale = np.zeros(b)
    for row in range(r):
        i = far_rows[row]
        m = far_mass[row] / two_pi
        mass[i], first[i, 0], first[i, 1] = m, flux_y[row], flux_x[row]
        log_scale[i] = -0.5 * dist2[i]
        for j in range(width):
            g_j, tphi = g_edge[row * width + j], tphi_edge[row * width + j]
            t_a, ux, uy = table[_T_A, i, j], table[_UX, i, j], table[_UY, i, j]
            line_x = (table[_AX, i, j] - t_a * ux) * g_j + ux * tphi
            line_y = (table[_AY, i, j] - t_a * uy) * g_j + uy * tphi
            sums[0, j], sums[1, j] = uy * line_x, uy * line_y
            sums[2, j], sums[3, j] = -ux * line_x, -ux * line_y
        o00 = m * 1.0 - _row_sum(sums[0])
        o01 = m * 0.0 - _row_sum(sums[1])
        o10 = m * 0.0 - _row_sum(sums[2])
        o11 = m * 1.0 - _row_sum(sums[3])
        second[i, 0, 0], second[i, 1, 1] = 0.5 * (o00 + o00), 0.5 * (o11 + o11)
        second[i, 0, 1], second[i, 1, 0] = 0.5 * (o01 + o10), 0.5 * (o10 + o01)
    m00, m01, m11 = l00 * l00 + l10 * l10, l10 * l11, l11 * l11
    costs = np.empty(b)
    for i in range(b):
        m = _maximum_zero(mass[i])
        px = (p[i, 0] - means[0]) / l00
        py = ((p[i, 1] - means[1]) - l10 * px) / l11
        f0, f1 = first[i, 0], first[i, 1]
        c00 = (second[i, 0, 0] - px * f0) - px * f0 + px * px * m
        c01 = (second[i, 0, 1] - px * f1) - py * f0 + px * py * m
        c11 = (second[i, 1, 1] - py * f1) - py * f1 + py * py * m
        trace = m00 * c00 + 2.0 * m01 * c01 + m11 * c11
        costs[i] = _maximum_zero(trace * np.exp(log_scale[i]))
    return _row_sum(costs)


@njit(cache=True, error_model="numpy")
def far_pieces(ends, h2, dist2, usable, decay_cut, linear_below):  # pragma: no cover - compiled
    """The far path's pieces of the flat edges (:func:`oavc.density._far_pieces` with
    :func:`oavc.density._piece_integrals`' inputs), in their order: the ``+t`` side of every
    edge, then the ``-t`` side.

    ``ends (2, E)`` are ``t_a, t_b``, ``h2 (E,)`` the squared line distances, ``dist2 (E,)``
    each edge's cell distance squared, ``usable (E,)`` the edges to integrate. Returns the
    pieces' edges (P,), the rows ``(t0^2, B, C, log_pref)`` (P, 4) that the node map turns into
    the nodes' values, and ``h2`` of each piece (P,). ``max``/``min`` are numpy's (equal values
    give the second operand, NaN propagates).
    """
    count = h2.shape[0]
    edge = np.empty(2 * count, dtype=np.int64)
    starts = np.empty(2 * count)
    stops = np.empty(2 * count)
    prefs = np.empty(2 * count)
    pieces = 0
    for side in range(2):
        for e in range(count):
            if side == 0:
                t0, t1 = ends[0, e] * 1.0, -(ends[1, e] * -1.0)
            else:
                t0, t1 = ends[1, e] * -1.0, -(ends[0, e] * 1.0)
            t0 = _maximum_zero(t0)
            t1 = _maximum_zero(t1)
            log_pref = 0.5 * (dist2[e] - h2[e] - t0 * t0)
            if t1 > t0 and log_pref > -decay_cut and usable[e]:
                edge[pieces], starts[pieces], stops[pieces] = e, t0, t1
                prefs[pieces] = log_pref
                pieces += 1
    rows = piece_node_terms(
        starts[:pieces], stops[:pieces], prefs[:pieces], linear_below, decay_cut
    )
    piece_h2 = np.empty(pieces)
    for q in range(pieces):
        piece_h2[q] = h2[edge[q]]
    return edge[:pieces].copy(), rows, piece_h2


@njit(cache=True)
def _maximum_zero(value):  # pragma: no cover - compiled
    """``np.maximum(value, 0.0)``: ``value`` if above 0 or NaN, else +0.0."""
    return value if value > 0.0 or value != value else 0.0


@njit(cache=True, error_model="numpy")
def far_node_values(nodes, piece_h2, n_nodes):  # pragma: no cover - compiled
    """The integrands at the Gauss-Legendre nodes of :func:`oavc.density._piece_integrals`:
    ``f = slope / sqrt(t^2) * exp(exponent)`` and ``f / (h2 + t^2)``, each (P, n_nodes), from
    the nodes' values ``(t^2, slope, exponent)`` (P, 3 n_nodes)."""
    pieces = nodes.shape[0]
    f = np.empty((pieces, n_nodes))
    f_k = np.empty((pieces, n_nodes))
    for q in range(pieces):
        for j in range(n_nodes):
            t_sq = nodes[q, j]
            value = nodes[q, n_nodes + j] / np.sqrt(t_sq)
            value *= np.exp(nodes[q, 2 * n_nodes + j])
            f[q, j] = value
            f_k[q, j] = value / (piece_h2[q] + t_sq)
    return f, f_k


@njit(cache=True)
def far_edge_sums(edge, h, g, k, count, mass_scale, g_scale):  # pragma: no cover - compiled
    """Per edge (count,): ``mass_scale * sum h k`` and ``g_scale * sum g`` over its pieces, in
    the pieces' order (numpy's ``bincount``)."""
    mass, flux = np.zeros(count), np.zeros(count)
    for q in range(edge.shape[0]):
        e = edge[q]
        mass[e] += h[e] * k[q]
        flux[e] += g[q]
    for e in range(count):
        mass[e] *= mass_scale
        flux[e] *= g_scale
    return mass, flux


@njit(cache=True)
def _maximum(a, b):  # pragma: no cover - compiled
    """``np.maximum(a, b)``: NaN propagates, equal values give ``b``."""
    return a if a > b or a != a else b


@njit(cache=True)
def _minimum(a, b):  # pragma: no cover - compiled
    """``np.minimum(a, b)``: NaN propagates, equal values give ``b``."""
    return a if a < b or a != a else b


@njit(cache=True)
def _segment_sum(values, start, stop):  # pragma: no cover - compiled
    """``np.add.reduceat``'s sum of ``values[start:stop]``: the first value plus numpy's
    pairwise sum of the rest (from -0.0 below 8 values)."""
    count = stop - start - 1
    if count < 8:
        rest = -0.0
        for i in range(start + 1, stop):
            rest += values[i]
        return values[start] + rest
    return values[start] + _pairwise(values, start + 1, count)


@njit(cache=True)
def _complex_segment_sum(values, start, stop):  # pragma: no cover - compiled
    """One component (``values``, real or imaginary parts) of ``np.add.reduceat``'s sum of
    complex ``[start:stop]``: the first value plus numpy's complex pairwise sum of the rest
    (four running sums from 4 values on; at most 64 values)."""
    count = stop - start - 1
    first = start + 1
    if count < 4:
        rest = -0.0
        for i in range(first, stop):
            rest += values[i]
        return values[start] + rest
    r0, r1, r2, r3 = values[first], values[first + 1], values[first + 2], values[first + 3]
    i = 4
    while i < count - count % 4:
        r0 += values[first + i]
        r1 += values[first + i + 1]
        r2 += values[first + i + 2]
        r3 += values[first + i + 3]
        i += 4
    rest = (r0 + r1) + (r2 + r3)
    while i < count:
        rest += values[first + i]
        i += 1
    return values[start] + rest


@njit(cache=True, error_model="numpy")
def flat_edges(
    verts, starts, ends, means, l00, l10, l11, shared, far_distance2, decay_cut, linear_below
):  # pragma: no cover - compiled; tested against the numpy formulation
    """The whitened edges of :func:`oavc.density._flat_moments` and the far path's pieces.

    ``verts (E, 2)`` counter-clockwise cells, cell ``c`` the rows ``starts[c]:ends[c]``;
    ``means (1 or c, 2)``; ``l00, l10, l11`` the Cholesky entries, (1,) with ``shared``, else
    (c,). The shared map is numpy's ``rel @ inverse_t`` (OpenBLAS: fused multiply-adds from +0);
    the complex operations are numpy's (``abs`` as ``larger * sqrt(fma(r, r, 1))``, division by
    a real as Smith's, products as ``fma(ar, br, -(ai bi)) + i fma(ar, bi, ai br)``).

    Returns ``ok`` (False where numpy's formulation gives up: a zero-length edge, an edge line
    through the mean, a clockwise cell), per edge the whitened start ``(E, 2)``, ``conj(u)``
    ``(E, 2)``, ``ends = (t_a, t_b)`` (2, E) and ``h`` (E,), per cell ``inside``, ``dist2`` and
    ``far`` (c,), and the pieces of :func:`far_pieces` of the far cells' edges.
    """
    count, cells = verts.shape[0], starts.shape[0]
    start_w, u_conj = np.empty((count, 2)), np.empty((count, 2))
    t_ends, h = np.empty((2, count)), np.empty(count)
    inside, dist2 = np.empty(cells, dtype=np.bool_), np.empty(cells)
    far = np.zeros(cells, dtype=np.bool_)
    edge_dist2, edge_far = np.empty(count), np.zeros(count, dtype=np.bool_)
    h2, area = np.empty(count), np.empty(count)
    ok = True
    if shared:
        i00, i01, i11 = 1.0 / l00[0], -l10[0] / (l00[0] * l11[0]), 1.0 / l11[0]
    for c in range(cells):
        s = c if means.shape[0] > 1 else 0
        for e in range(starts[c], ends[c]):
            rx, ry = verts[e, 0] - means[s, 0], verts[e, 1] - means[s, 1]
            if shared:
                start_w[e, 0] = _fma(ry, 0.0, _fma(rx, i00, 0.0))
                start_w[e, 1] = _fma(ry, i11, _fma(rx, i01, 0.0))
            else:
                start_w[e, 0] = rx / l00[c]
                start_w[e, 1] = (ry - l10[c] * start_w[e, 0]) / l11[c]
    for c in range(cells):
        low_h, low_d = np.inf, np.inf
        for e in range(starts[c], ends[c]):
            nxt = e + 1 if e + 1 < ends[c] else starts[c]
            ax, ay = start_w[e, 0], start_w[e, 1]
            dx, dy = start_w[nxt, 0] - ax, start_w[nxt, 1] - ay
            big, small = max(abs(dx), abs(dy)), min(abs(dx), abs(dy))
            if big == 0.0:
                ok = False
                big = 1.0
            ratio = small / big
            length = big * np.sqrt(_fma(ratio, ratio, 1.0))
            rat = 0.0 / length  # Smith's division of conj(d) by length + 0i
            scale = 1.0 / (length + 0.0 * rat)
            ur, ui = (dx + -dy * rat) * scale, (-dy - dx * rat) * scale
            u_conj[e, 0], u_conj[e, 1] = ur, ui
            t_ends[0, e] = _fma(ax, ur, -(ay * ui))
            h[e] = -_fma(ax, ui, ay * ur)
            bx, by = start_w[nxt, 0], start_w[nxt, 1]
            t_ends[1, e] = _fma(bx, ur, -(by * ui))
            if h[e] == 0.0:
                ok = False
            area[e] = length * h[e]
            h2[e] = h[e] * h[e]
            t_c = _maximum(t_ends[0, e], _minimum(t_ends[1, e], 0.0))
            low_h = _minimum(low_h, h[e]) if e > starts[c] else h[e]
            value = h2[e] + t_c * t_c
            low_d = _minimum(low_d, value) if e > starts[c] else value
        if _segment_sum(area, starts[c], ends[c]) < 0.0:
            ok = False
        inside[c] = low_h > 0.0
        dist2[c] = 0.0 if inside[c] else low_d
        far[c] = dist2[c] > far_distance2
        for e in range(starts[c], ends[c]):
            edge_dist2[e], edge_far[e] = dist2[c], far[c]
    edge, rows, piece_h2 = far_pieces(t_ends, h2, edge_dist2, edge_far, decay_cut, linear_below)
    return ok, start_w, u_conj, t_ends, h, inside, dist2, far, edge, rows, piece_h2


@njit(cache=True, error_model="numpy")
def flat_moments(
    starts,
    ends,
    start_w,
    u_conj,
    t_ends,
    h,
    inside,
    dist2,
    far,
    edge,
    g_pieces,
    k_pieces,
    sqrt_half,
    g_scale,
    two_pi,
):  # pragma: no cover - compiled; tested against the numpy formulation
    """Masses and whitened centroids of :func:`oavc.density._flat_moments` from
    :func:`flat_edges`' output and the far pieces' integrals ``g_pieces, k_pieces`` (P,).

    Near edges take the closed form (scipy's Owen's T and erfc), far edges their pieces' sums;
    the per-cell sums are ``np.add.reduceat``'s. Returns ``ok`` (False where numpy's
    formulation gives up: a mass that is not positive, a centroid that is not finite or
    outside its cell), the scaled masses (c,), the true masses (c,, ``mass exp(-dist2 / 2)``
    for the far cells) and the whitened centroids (c, 2).
    """
    count, cells = h.shape[0], starts.shape[0]
    mass_e, flux_r, flux_i = np.empty(count), np.empty(count), np.empty(count)
    far_mass, far_g = far_edge_sums(edge, h, g_pieces, k_pieces, count, -1.0 / two_pi, 1.0 / two_pi)
    mass, masses = np.empty(cells), np.empty(cells)
    centroid = np.empty((cells, 2))
    ok = True
    for c in range(cells):
        for e in range(starts[c], ends[c]):
            if far[c]:
                mass_e[e], g = far_mass[e], far_g[e]
            else:
                t_a, t_b, line = t_ends[0, e], t_ends[1, e], h[e]
                scale = abs(line)
                mass_e[e] = _owens_t(scale, t_a / line, 0) - _owens_t(scale, t_b / line, 0)
                sigma = math.copysign(sqrt_half, t_b)
                tails = _erfc(sigma * t_a, 0) - _erfc(sigma * t_b, 0)
                g = tails * math.copysign(g_scale, sigma)
                g *= np.exp(-0.5 * (line * line))
            ur, ui = u_conj[e, 0], u_conj[e, 1]
            flux_r[e] = _fma(ur, g, -(ui * 0.0))  # conj(u) * (g + 0i)
            flux_i[e] = _fma(ur, 0.0, ui * g)
        total = _maximum(
            (1.0 if inside[c] else 0.0) + _segment_sum(mass_e, starts[c], ends[c]), 0.0
        )
        sum_r = _complex_segment_sum(flux_r, starts[c], ends[c])
        sum_i = -_complex_segment_sum(flux_i, starts[c], ends[c])  # conj
        first_r = _fma(0.0, sum_r, -(1.0 * sum_i))  # 1j * conj(sum)
        first_i = _fma(0.0, sum_i, 1.0 * sum_r)
        mass[c] = total
        if not total > 0.0:
            ok = False
            total = 1.0
        rat = 0.0 / total  # Smith's division by total + 0i
        scale = 1.0 / (total + 0.0 * rat)
        cr, ci = (first_r + first_i * rat) * scale, (first_i - first_r * rat) * scale
        if not (np.isfinite(cr) and np.isfinite(ci)):
            ok = False
        centroid[c, 0], centroid[c, 1] = cr, ci
        low = np.inf
        for e in range(starts[c], ends[c]):
            dr, di = cr - start_w[e, 0], ci - start_w[e, 1]
            side = _fma(u_conj[e, 0], di, u_conj[e, 1] * dr)  # Im(conj(u) (c - a))
            low = _minimum(low, side) if e > starts[c] else side
        if low < 0.0:
            ok = False
        masses[c] = mass[c] * np.exp(-0.5 * dist2[c]) if far[c] else mass[c]
    return ok, mass, masses, centroid
