"""daqp workspaces driven through daqp's own C functions, one compiled pass per group of agents.

`oavc.controllers.mpc_daqp.LeastDistanceQP` shares one daqp workspace among the agents whose
problems have the same row count. Through ``daqp.Model.update(f, A, bupper, blower, sense)``
every agent's solve had daqp copy all of its ~229 rows into its matrix M and normalize each
(``daqp_update_M``: a copy and two passes over M), though only the agent's cell rows differ from
the previous agent's. Here the workspace is daqp's (``setup_daqp_main``, as ``daqp.Model.setup``
does it), and an agent's update is split as daqp would do it:

- its cell rows are formed (into the constraint matrix A, which daqp reads when it refines the
  solution) and written into M normalized with daqp's arithmetic in daqp's order (``A_ij RinvD_j``,
  the sum of squares from the left, ``1 / sqrt``, one product per entry); the constant rows of M,
  normalized by the setup, stay;
- ``v = f RinvD`` and ``d = b scaling + M v`` (``daqp_update_v``, ``daqp_update_d``) for every
  row, ``M v`` summed in the order of the wheel's compiled loop (see `_row_products`), four
  and two rows at a time where daqp does one;
- ``reset_daqp_workspace`` (what ``daqp_update_M`` does after forming M), then
  ``daqp_update_ldp`` with the mask of the senses alone: the senses copied and checked against
  the bounds and the warm start activated exactly as in the full update.

M, its scaling, v and d come out as daqp's own update forms them, bit for bit, and the answers as
``daqp.Model``'s (tests/test_mpc_workspace.py: a daqp built to sum in another order fails
there). Measured on paper_moving_target's recorded calls (CPU, A/B in one shell): the MPC tick
0.68 -> 0.40 ms renewing only the cell rows, at n = 100 5.2 -> 2.2 ms, and 2.28 -> 2.14 ms with
v and d formed here (daqp's ``update_d`` alone took ~8 us of the ~20 us per agent). Forming
the cell rows side by side (transposed, so that the sums run along SIMD lanes) and copying them
into M measured slower (19 against 15 us per agent at n = 100), and so did forming A, M and the
norms in one pass four rows at a time (no difference within the scatter): dropped.

The full update leaves M untouched when the bounds are inconsistent (``upper < lower``); the
bounds built by `LeastDistanceQP` never are (the speed rows are at least ``2 v_max cos(pi/8)``
wide, the rest rows equalities, the others one-sided). A cell row of (nearly) zero norm, which
daqp marks as a zero row, and the retry of a rejected warm start from scratch take daqp's full
update, as before.

The C functions are called from numba (``types.ExternalFunction`` resolves them by name in the
extension module, made visible to LLVM when the first workspace is built), so the loop over a
group's agents, the cell-row products (``fma(a_1, b_1, a_0 b_0)``: what OpenBLAS's ``matmul``
gives for the inner dimension 2, bit for bit) and the copies of the answers are one call. A
workspace sees the agents of its row count in the same order as before, so it does the same
work: grouping the agents by row count changes no answer.
"""

from __future__ import annotations

import ctypes
import functools
import importlib.metadata
import math
import weakref

import daqp
import numpy as np
from numba import njit, types

from oavc.geometry import _fma

_MASK_FULL = 2 | 4 | 8 | 16  # DAQP_UPDATE_M | _v | _d | _sense (daqp.Model.update with A)
_MASK_SENSE = 16  # DAQP_UPDATE_sense alone (M, v and d formed here)
_pointer, _double, _int = ctypes.c_void_p, ctypes.c_double, ctypes.c_int


class _Problem(ctypes.Structure):
    _fields_ = [
        *(("n", _int), ("m", _int), ("ms", _int)),
        *(("H", _pointer), ("f", _pointer), ("A", _pointer)),
        *(("bupper", _pointer), ("blower", _pointer), ("sense", _pointer)),
        *(("break_points", _pointer), ("nh", _int), ("problem_type", _int)),
    ]


class _Settings(ctypes.Structure):
    _fields_ = [
        *((name, _double) for name in ("primal_tol", "dual_tol", "zero_tol", "pivot_tol")),
        *(("progress_tol", _double), ("cycle_tol", _int), ("iter_limit", _int)),
        *((name, _double) for name in ("fval_bound", "eps_prox", "eta_prox", "rho_soft")),
        *((name, _double) for name in ("rel_subopt", "abs_subopt", "sing_tol")),
        *(("refactor_tol", _double), ("time_limit", _double), ("w_soft", _double)),
        *(("eq_reduction", _int), ("presolve", _int)),
    ]


class _Result(ctypes.Structure):
    _fields_ = [
        *(("x", _pointer), ("lam", _pointer), ("fval", _double), ("soft_slack", _double)),
        *(("exitflag", _int), ("iter", _int), ("nodes", _int)),
        *(("solve_time", _double), ("setup_time", _double)),
    ]


class _Workspace(ctypes.Structure):  # DAQPWorkspace (daqp 0.11.0 types.h), all of it
    _fields_ = [
        *(("qp", _pointer), ("n", _int), ("m", _int), ("ms", _int)),
        *((name, _pointer) for name in ("M", "dupper", "dlower", "Rinv", "v", "sense")),
        *((name, _pointer) for name in ("scaling", "RinvD", "x", "xold", "lam", "lam_star")),
        *(("u", _pointer), ("fval", _double), ("L", _pointer), ("D", _pointer)),
        *(("xldl", _pointer), ("zldl", _pointer), ("reuse_ind", _int), ("WS", _pointer)),
        *(("n_active", _int), ("iterations", _int), ("sing_ind", _int)),
        *(("prox_mask", _pointer), ("n_prox", _int), ("soft_slack", _double)),
        *(("settings", _pointer), ("bnb", _pointer), ("outer_iter", _int)),
        *((name, _pointer) for name in ("hierarchy", "avi", "eq", "timer", "Mu")),
        *((name, _pointer) for name in ("rho_ls", "rho_us", "w_ls", "w_us")),
        ("state", _int),
    ]


# Fields the compiled pass writes or reads, as slots of an int64 / int32 view of the structs
_F, _A = _Problem.f.offset // 8, _Problem.A.offset // 8
_BUPPER, _BLOWER = _Problem.bupper.offset // 8, _Problem.blower.offset // 8
_SENSE = _Problem.sense.offset // 8
_FVAL = _Result.fval.offset // 8
_EXITFLAG, _ITER = _Result.exitflag.offset // 4, _Result.iter.offset // 4

_reset = types.ExternalFunction("reset_daqp_workspace", types.void(types.intp))
_update_ldp = types.ExternalFunction(
    "daqp_update_ldp", types.int32(types.int32, types.intp, types.intp)
)
_solve = types.ExternalFunction("daqp_solve", types.void(types.intp, types.intp))


#: The daqp release whose structs (``_Problem`` ... ``_Workspace``) and compiled summation order
#: (``_row_products``) this module mirrors; pinned in pyproject.toml and requirements.lock.
DAQP_VERSION = "0.11.0"


@functools.cache
def _library() -> ctypes.CDLL:
    """daqp's extension module, its functions also made visible to the compiled passes.

    Raises RuntimeError for any other daqp release than :data:`DAQP_VERSION`: its structs could
    be laid out otherwise, and writing into them would corrupt memory instead of failing.
    """
    import llvmlite.binding as llvm

    installed = importlib.metadata.version("daqp")
    if installed != DAQP_VERSION:
        raise RuntimeError(
            f"daqp {installed} is installed, but oavc's MPC drives daqp {DAQP_VERSION}'s "
            f"workspace directly: install daqp=={DAQP_VERSION} (requirements.lock)"
        )

    llvm.load_library_permanently(daqp.__file__)
    library = ctypes.CDLL(daqp.__file__)
    library.setup_daqp_main.argtypes = [_pointer, _pointer, _pointer, _int]
    library.setup_daqp_main.restype = _int
    for name in ("allocate_daqp_settings", "free_daqp_workspace", "free_daqp_ldp"):
        getattr(library, name).argtypes = [_pointer]
        getattr(library, name).restype = None
    return library


def _view(struct: ctypes.Structure, dtype) -> np.ndarray:
    """A numpy view of a ctypes struct's memory (the compiled pass writes pointers into it)."""
    return np.frombuffer((ctypes.c_char * ctypes.sizeof(struct)).from_buffer(struct), dtype)


def _array(address: int, shape: tuple[int, ...]) -> np.ndarray:
    """A numpy view of ``prod(shape)`` doubles of daqp's memory at ``address``."""
    return np.ctypeslib.as_array(ctypes.cast(address, ctypes.POINTER(_double)), shape)


def _free(library, work) -> None:
    """What ``daqp.Model`` frees of its workspace (the struct itself is ctypes')."""
    library.free_daqp_workspace(ctypes.byref(work))
    library.free_daqp_ldp(ctypes.byref(work))


class Workspace:
    """One daqp workspace for problems ``min 1/2 |w|^2 + f'w  s.t.  lower <= A w <= upper`` with
    ``A`` of a fixed row count whose first ``cell_start`` rows never change.

    Parameters
    ----------
    rows : np.ndarray
        A, shape (m, n), C order: kept and used by every solve (the cell rows are renewed in it).
    cell_start : int
        Rows before the cell rows (constant).
    linear, upper, lower : np.ndarray
        The first problem's f (n,) and bounds (m,), rows of C-ordered arrays.
    sense : np.ndarray
        Its constraint senses (warm start), intc, shape (m,).
    settings : dict
        daqp settings (as ``daqp.Model.settings``), the others at daqp's defaults.
    """

    def __init__(self, rows, cell_start: int, linear, upper, lower, sense, settings: dict):
        library = _library()
        self.rows, self.cell_start = rows, cell_start
        n_rows, n = rows.shape
        self._identity = np.eye(n)
        self.x, self.lam = np.zeros(n), np.zeros(n_rows)
        self.cold = np.zeros(n_rows, dtype=np.intc)
        self._work, self._problem, self._result = _Workspace(), _Problem(), _Result()
        library.allocate_daqp_settings(ctypes.byref(self._work))
        daqp_settings = _Settings.from_address(self._work.settings)
        for name, value in settings.items():
            setattr(daqp_settings, name, value)
        self.zero_tol = daqp_settings.zero_tol
        problem = self._problem
        problem.n, problem.m, problem.ms = n, n_rows, 0
        problem.H, problem.A = self._identity.ctypes.data, rows.ctypes.data
        problem.f, problem.sense = linear.ctypes.data, sense.ctypes.data
        problem.bupper, problem.blower = upper.ctypes.data, lower.ctypes.data
        setup_time = _double()
        flag = library.setup_daqp_main(
            ctypes.byref(problem), ctypes.byref(self._work), ctypes.byref(setup_time), 0
        )
        if flag < 0:
            raise RuntimeError(f"daqp setup failed (exit flag {flag})")
        weakref.finalize(self, _free, library, self._work)
        work = self._work
        if work.Rinv or work.ms:  # the least-distance form: H diagonal, no simple bounds
            raise RuntimeError("daqp workspace: expected a diagonal Hessian and no simple bounds")
        self.M, self.scaling = _array(work.M, (n_rows, n)), _array(work.scaling, (n_rows,))
        self.rinv_d = _array(work.RinvD, (n,)).copy() if work.RinvD else np.ones(n)
        self.v = _array(work.v, (n,))
        self.dupper, self.dlower = _array(work.dupper, (n_rows,)), _array(work.dlower, (n_rows,))
        self.sums = np.zeros(n_rows)  # scratch of the compiled pass
        self._result.x, self._result.lam = self.x.ctypes.data, self.lam.ctypes.data
        self.pointers = np.array(
            [ctypes.addressof(work), ctypes.addressof(problem), ctypes.addressof(self._result)],
            dtype=np.intp,
        )
        self.problem_slots = _view(problem, np.int64)
        self.result_slots, self.result_values = (_view(self._result, t) for t in (np.int32, float))

    def solve(self, members, agents, cell_a, basis, linear, upper, lower, warm, first_set_up,
              solutions, multipliers) -> int:  # fmt: skip
        """Solve agents ``agents[members]`` in order (see `solve_group`); daqp iterations."""
        return solve_group(
            self.pointers, self.problem_slots, self.result_slots, self.result_values,
            self.rows, self.M, self.scaling, self.rinv_d, self.v, self.dupper, self.dlower,
            self.sums, self.x, self.lam, self.cold, self.zero_tol, self.cell_start,
            first_set_up, members, agents, cell_a, basis, linear, upper, lower, warm,
            solutions, multipliers,
        )  # fmt: skip


@njit(cache=True)
def solve_group(
    pointers, problem_slots, result_slots, result_values, rows, M, scaling, rinv_d, v, dupper,
    dlower, sums, x, lam, cold, zero_tol, cell_start, first_set_up, members, agents, cell_a,
    basis, linear, upper, lower, warm, solutions, multipliers,
):  # fmt: skip  # pragma: no cover - compiled; tested in tests/test_mpc_workspace.py
    """Solve, in order, the problems of agents ``i = agents[j]``, ``j`` in ``members``, on one
    workspace: ``w`` into ``solutions[j]`` (NaN where daqp failed), multipliers into
    ``multipliers[j, :m]`` (0 where it failed); returns the daqp iterations of the last solve of
    each. Agent i's cell rows are ``cell_a[i, r] . basis[:, k n : (k + 1) n]`` (cell row r, step
    k, N = ``basis.shape[1] / n`` steps), its problem ``linear[i]``, ``upper[i, :m]``,
    ``lower[i, :m]``, senses ``warm[i, :m]``. With ``first_set_up`` the first member's problem is
    the one the workspace was set up with (solved without an update)."""
    work, problem, result = pointers[0], pointers[1], pointers[2]
    n_rows, n = M.shape
    n_steps = basis.shape[1] // n
    iterations = 0
    for jj in range(members.shape[0]):
        j, i = members[jj], agents[members[jj]]
        if jj > 0 or not first_set_up:
            for r in range((n_rows - cell_start) // n_steps):
                a_0, a_1 = cell_a[i, r, 0], cell_a[i, r, 1]
                for k in range(n_steps):
                    row = cell_start + r * n_steps + k
                    for c in range(n):
                        value = _fma(a_1, basis[1, k * n + c], _fma(a_0, basis[0, k * n + c], 0.0))
                        rows[row, c] = value
                        M[row, c] = value * rinv_d[c]
            _squared_norms(M, cell_start, n_rows, sums)
            zero_row = False
            for row in range(cell_start, n_rows):
                if sums[row] < zero_tol:  # a zero row: daqp's full update marks it
                    zero_row = True
                else:
                    factor = 1 / math.sqrt(sums[row])
                    scaling[row] = factor
                    for c in range(n):
                        M[row, c] *= factor
            problem_slots[_F] = linear.ctypes.data + i * linear.strides[0]
            problem_slots[_BUPPER] = upper.ctypes.data + i * upper.strides[0]
            problem_slots[_BLOWER] = lower.ctypes.data + i * lower.strides[0]
            problem_slots[_SENSE] = warm.ctypes.data + i * warm.strides[0]
            if zero_row:
                _update_ldp(_MASK_FULL, work, problem)
            else:  # daqp_update_v and daqp_update_d, then the senses by daqp
                for c in range(n):
                    v[c] = linear[i, c] * rinv_d[c]
                _row_products(M, v, sums)
                for row in range(n_rows):
                    dupper[row] = upper[i, row] * scaling[row] + sums[row]
                    dlower[row] = lower[i, row] * scaling[row] + sums[row]
                _reset(work)
                _update_ldp(_MASK_SENSE, work, problem)
        flag = _solve_once(work, result, result_slots, result_values)
        if flag < 1 and _any(warm[i, :n_rows]):  # a rejected warm start: once more from scratch
            problem_slots[_SENSE] = cold.ctypes.data
            _update_ldp(_MASK_FULL, work, problem)
            flag = _solve_once(work, result, result_slots, result_values)
        iterations += result_slots[_ITER]
        for c in range(n):
            solutions[j, c] = x[c] if flag >= 1 else np.nan
        for c in range(n_rows):
            multipliers[j, c] = lam[c] if flag >= 1 else 0.0
    return iterations


@njit(cache=True)
def _squared_norms(M, first, last, out):  # pragma: no cover - compiled
    """``out[r] = sum_c M[r, c]^2`` summed from the left (``daqp_normalize_M``), rows ``first <= r
    < last``: four rows at a time (four independent sums in flight)."""
    n = M.shape[1]
    r = first
    while r + 4 <= last:
        s_0 = s_1 = s_2 = s_3 = 0.0
        for c in range(n):
            s_0 += M[r, c] * M[r, c]
            s_1 += M[r + 1, c] * M[r + 1, c]
            s_2 += M[r + 2, c] * M[r + 2, c]
            s_3 += M[r + 3, c] * M[r + 3, c]
        out[r], out[r + 1], out[r + 2], out[r + 3] = s_0, s_1, s_2, s_3
        r += 4
    for row in range(r, last):
        total = 0.0
        for c in range(n):
            total += M[row, c] * M[row, c]
        out[row] = total


@njit(cache=True)
def _row_products(M, v, out):  # pragma: no cover - compiled
    """``out[r] = M[r] . v`` in the order of daqp's compiled ``daqp_update_d`` (the wheel's loop
    is vectorized two lanes wide: per block of 4 columns ``lane_0 += p_c+2 + p_c``, ``lane_1 +=
    p_c+3 + p_c+1``, then ``lane_1 + lane_0`` and the last ``n mod 4`` terms from the left; fewer
    than 4 columns: from the left); two rows at a time."""
    n_rows, n = M.shape
    blocks = n // 4 if n >= 4 else 0
    r = 0
    while r < n_rows:
        rows = 2 if r + 1 < n_rows else 1
        lane_00 = lane_01 = lane_10 = lane_11 = 0.0
        for q in range(blocks):
            c = 4 * q
            lane_00 += M[r, c + 2] * v[c + 2] + M[r, c] * v[c]
            lane_01 += M[r, c + 3] * v[c + 3] + M[r, c + 1] * v[c + 1]
            if rows == 2:
                lane_10 += M[r + 1, c + 2] * v[c + 2] + M[r + 1, c] * v[c]
                lane_11 += M[r + 1, c + 3] * v[c + 3] + M[r + 1, c + 1] * v[c + 1]
        total_0, total_1 = lane_01 + lane_00, lane_11 + lane_10
        for c in range(4 * blocks, n):
            total_0 += M[r, c] * v[c]
            if rows == 2:
                total_1 += M[r + 1, c] * v[c]
        out[r] = total_0
        if rows == 2:
            out[r + 1] = total_1
        r += rows


@njit(cache=True)
def _solve_once(work, result, result_slots, result_values):  # pragma: no cover - compiled
    """``daqp_solve`` on a result with zeroed figures (as ``daqp.Model.solve``); its exit flag."""
    for k in range(_FVAL, result_values.shape[0]):
        result_values[k] = 0.0
    _solve(result, work)
    return result_slots[_EXITFLAG]


@njit(cache=True)
def _any(values):  # pragma: no cover - compiled
    """``values.any()``."""
    for value in values:
        if value != 0:
            return True
    return False
