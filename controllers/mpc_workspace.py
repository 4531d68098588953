"""daqp workspaces driven through daqp's own C functions, one compiled pass per group of agents.

`oavc.controllers.mpc_daqp.LeastDistanceQP` shares one daqp workspace among the agents whose
problems have the same row count. Through ``daqp.Model.update(f, A, bupper, blower, sense)``
every agent's solve had daqp copy all of its ~229 rows into its matrix M and normalize each
(``daqp_update_M``: a copy and two passes over M), though only the agent's cell rows differ from
the previous agent's. Here the workspace is daqp's (``setup_daqp_main``, as ``daqp.Model.setup``
does it), and an agent's update is split as daqp would do it:

- its cell rows are formed (into the constraint matrix A, which daqp reads when it refines the
  solution) and written into M normalized with daqp's arithmetic in daqp's order (``A_ij RinvD_j``,
  the sum of squares from the left, ``1 / sqrt``, one product per entry: the same numbers bit
  for bit, checked against daqp's own M in tests/test_mpc_workspace.py); the constant rows of M,
  normalized by the setup, stay;
- ``reset_daqp_workspace`` (what ``daqp_update_M`` does after forming M), then
  ``daqp_update_ldp`` with the mask of the linear term, the bounds and the senses (not of M):
  the senses copied and checked against the bounds, ``v``, ``d = b scaling + M v`` and the warm
  start activated exactly as in the full update.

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
import math
import weakref

import daqp
import numpy as np
from numba import njit, types

from oavc.geometry import _fma

_MASK_FULL = 2 | 4 | 8 | 16  # DAQP_UPDATE_M | _v | _d | _sense (daqp.Model.update with A)
_MASK_KEEP_M = 4 | 8 | 16  # the same without M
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


@functools.cache
def _library() -> ctypes.CDLL:
    """daqp's extension module, its functions also made visible to the compiled passes."""
    import llvmlite.binding as llvm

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
        self._result.x, self._result.lam = self.x.ctypes.data, self.lam.ctypes.data
        self.pointers = np.array(
            [ctypes.addressof(work), ctypes.addressof(problem), ctypes.addressof(self._result)],
            dtype=np.intp,
        )
        self.problem_slots, self.result_slots = (
            _view(problem, np.int64),
            _view(self._result, np.int32),
        )
        self.result_values = _view(self._result, np.float64)

    def solve(self, members, agents, cell_a, basis, linear, upper, lower, warm, first_set_up,
              solutions, multipliers) -> int:  # fmt: skip
        """Solve agents ``agents[members]`` in order (see `solve_group`); daqp iterations."""
        return solve_group(
            self.pointers, self.problem_slots, self.result_slots, self.result_values,
            self.rows, self.M, self.scaling, self.rinv_d, self.x, self.lam, self.cold,
            self.zero_tol, self.cell_start, first_set_up, members, agents, cell_a, basis,
            linear, upper, lower, warm, solutions, multipliers,
        )  # fmt: skip


@njit(cache=True)
def solve_group(
    pointers, problem_slots, result_slots, result_values, rows, M, scaling, rinv_d, x, lam, cold,
    zero_tol, cell_start, first_set_up, members, agents, cell_a, basis, linear, upper, lower,
    warm, solutions, multipliers,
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
        mask = _MASK_KEEP_M
        if jj > 0 or not first_set_up:
            for r in range((n_rows - cell_start) // n_steps):
                a_0, a_1 = cell_a[i, r, 0], cell_a[i, r, 1]
                for k in range(n_steps):
                    row = cell_start + r * n_steps + k
                    total = 0.0
                    for c in range(n):
                        value = _fma(a_1, basis[1, k * n + c], _fma(a_0, basis[0, k * n + c], 0.0))
                        rows[row, c] = value
                        entry = value * rinv_d[c]
                        M[row, c] = entry
                        total += entry * entry
                    if total < zero_tol:  # a zero row: daqp's full update marks it
                        mask = _MASK_FULL
                    else:
                        factor = 1 / math.sqrt(total)
                        scaling[row] = factor
                        for c in range(n):
                            M[row, c] *= factor
            problem_slots[_F] = linear.ctypes.data + i * linear.strides[0]
            problem_slots[_BUPPER] = upper.ctypes.data + i * upper.strides[0]
            problem_slots[_BLOWER] = lower.ctypes.data + i * lower.strides[0]
            problem_slots[_SENSE] = warm.ctypes.data + i * warm.strides[0]
            if mask == _MASK_KEEP_M:
                _reset(work)
            _update_ldp(mask, work, problem)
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
def _solve_once(work, result, result_slots, result_values):  # pragma: no cover - compiled
    """``daqp_solve`` on a result with zeroed figures (as ``daqp.Model.solve``); its exit flag."""
    for k in range(_FVAL, result_values.shape[0]):
        result_values[k] = 0.0
    _solve(result, work)
    return result_slots[_EXITFLAG]


@njit(cache=True)
def _any(values):  # pragma: no cover - compiled
    for value in values:
        if value != 0:
            return True
    return False
