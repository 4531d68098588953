"""MuJoCo's ``mj_step1`` / ``mj_step2`` and the monotonic clock, called from compiled code.

The fast path's run of quiet steps (:func:`oavc.fastpath._run_quiet`) is one compiled loop; it
calls the C functions of the MuJoCo library the Python bindings loaded (the same library, found
with ``RTLD_NOLOAD``: it is never loaded a second time) through their addresses, and reads
``clock_gettime(CLOCK_MONOTONIC)`` (the clock of ``time.perf_counter``) for the stage timers.
The addresses are arguments, never constants of the compiled code, so the kernels can be cached
on disk.

The bindings wrap each call in an error interceptor that turns ``mju_error`` into a Python
exception; a direct call has none (MuJoCo's default handler would end the process). So the
loop calls them only where nothing in the step can raise one (:func:`direct_calls_safe`): on
steps with contact detection off in a model without any other constraint (no constraint rows:
every step allocates the same memory as one the bindings already ran), no plugins, no Python
callbacks (the bindings turn a raising one into ``mju_error``; the compiled loop reads MuJoCo's
callback globals before it starts). Warnings (a diverging state)
go to MuJoCo's log handler as through the bindings, and the bad-state counts are checked after
each step as before.
"""

from __future__ import annotations

import ctypes
import functools
import glob
import os
import time

import mujoco
import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.extending import intrinsic

#: The entries of :func:`addresses`: the functions, the clock's id, MuJoCo's timer callback
#: (its global's address and the value it holds without a Python one), then the globals of the
#: callbacks that must be unset (:data:`HOOKS`).
STEP1, STEP2, CLOCK, CLOCK_ID, TIMER, TIMER_DEFAULT, FIRST_HOOK = range(7)
HOOKS = (
    "mjcb_passive", "mjcb_control", "mjcb_contactfilter", "mjcb_sensor", "mjcb_act_dyn",
    "mjcb_act_gain", "mjcb_act_bias", "mju_user_warning", "mju_user_error",
)  # fmt: skip
N_HOOKS = len(HOOKS)


@functools.cache
def addresses() -> np.ndarray | None:
    """The addresses of :data:`STEP1` ... (int64), or None where MuJoCo cannot be called
    directly (then the Python loop)."""
    clock_id = getattr(time, "CLOCK_MONOTONIC", None)
    if os.name != "posix" or clock_id is None or ctypes.sizeof(ctypes.c_long) != 8:
        return None  # (a 64-bit struct timespec below)
    if mujoco.get_mjcb_time() is not None:  # the timer's default value is read below
        return None
    here = os.path.dirname(mujoco.__file__)
    for path in sorted(glob.glob(os.path.join(here, "libmujoco.so*"))):
        try:  # the bindings' own copy, already loaded: never a second one
            library = ctypes.CDLL(path, mode=os.RTLD_NOLOAD)
            libc = ctypes.CDLL(None)
            functions = (library.mj_step1, library.mj_step2, libc.clock_gettime)
            timer = ctypes.c_void_p.in_dll(library, "mjcb_time")
            hooks = [ctypes.c_void_p.in_dll(library, name) for name in HOOKS]
        except (OSError, AttributeError, ValueError):
            continue
        found = [ctypes.cast(f, ctypes.c_void_p).value for f in functions]
        timers = [ctypes.addressof(timer), timer.value or 0]
        return np.array(
            [*found, clock_id, *timers, *(ctypes.addressof(h) for h in hooks)], dtype=np.int64
        )
    return None


def direct_calls_safe(model: mujoco.MjModel) -> bool:
    """Whether ``mj_step1`` / ``mj_step2`` of ``model`` can be called without the bindings'
    error interceptor on steps with contact detection off (module doc): the functions found,
    no constraint but contacts (equality, limits, tendons, friction loss, flexes) and no
    plugins. The callbacks are checked before each compiled run (:func:`no_callbacks`)."""
    return (
        addresses() is not None
        and model.neq == model.ntendon == model.nflex == model.nplugin == 0
        and no_joint_constraints(model)
    )


def no_joint_constraints(model: mujoco.MjModel) -> bool:
    """No joint limit and no friction loss: the part of :func:`direct_calls_safe` that a user
    can change after load (writable model arrays), so it is checked again before each compiled
    run."""
    return not model.jnt_limited.any() and not (model.dof_frictionloss > 0).any()


@njit(cache=True)
def no_callbacks(calls):  # pragma: no cover - compiled
    """Whether MuJoCo's callback globals (``calls``: :func:`addresses`) are unset, its timer at
    its default: nothing in a step can call Python (whose errors the bindings turn into
    ``mju_error``)."""
    if load_word(calls[TIMER]) != calls[TIMER_DEFAULT]:
        return False
    for k in range(N_HOOKS):
        if load_word(calls[FIRST_HOOK + k]) != 0:
            return False
    return True


@intrinsic
def load_word(typingctx, address):  # pragma: no cover - compiled
    """The int64 stored at ``address``."""
    signature = types.int64(types.int64)

    def codegen(context, builder, sig, args):
        word = ir.IntType(64)
        return builder.load(builder.inttoptr(args[0], word.as_pointer()))

    return signature, codegen


@intrinsic
def call_step(typingctx, function, model, data):  # pragma: no cover - compiled
    """``function(model, data)``: a C ``void (*)(const mjModel*, mjData*)`` at the address
    ``function``, with the structs' addresses (int64 each)."""
    signature = types.none(types.int64, types.int64, types.int64)

    def codegen(context, builder, sig, args):
        pointer = ir.IntType(8).as_pointer()
        kind = ir.FunctionType(ir.VoidType(), [pointer, pointer])
        callee = builder.inttoptr(args[0], kind.as_pointer())
        builder.call(callee, [builder.inttoptr(a, pointer) for a in args[1:]])
        return context.get_dummy_value()

    return signature, codegen


@intrinsic
def clock_ns(typingctx, function, clock_id):  # pragma: no cover - compiled
    """``clock_gettime(clock_id)`` at the address ``function``, in integer nanoseconds."""
    signature = types.int64(types.int64, types.int64)

    def codegen(context, builder, sig, args):
        i64 = ir.IntType(64)
        spec = builder.alloca(ir.LiteralStructType([i64, i64]))  # struct timespec (LP64)
        kind = ir.FunctionType(ir.IntType(32), [ir.IntType(32), spec.type])
        callee = builder.inttoptr(args[0], kind.as_pointer())
        builder.call(callee, [builder.trunc(args[1], ir.IntType(32)), spec])
        zero = ir.Constant(ir.IntType(32), 0)
        seconds = builder.load(builder.gep(spec, [zero, zero]))
        nanoseconds = builder.load(builder.gep(spec, [zero, ir.Constant(ir.IntType(32), 1)]))
        return builder.add(builder.mul(seconds, ir.Constant(i64, 1_000_000_000)), nanoseconds)

    return signature, codegen
