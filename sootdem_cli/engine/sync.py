"""What the threads of one persistent parallel region (loop.advance_team) synchronise with: atomic operations on
an int64 array, exposed to compiled code through numba ``@intrinsic`` (numba has no atomics of its own), a
spin barrier and the handshake that checks the threads really run at the same time.

The barrier spins with the CPU's ``pause`` (cheap, and it frees the core's resources for its hyper-thread
sibling), then gives its time slice away with ``sched_yield`` so that a loaded machine is not made slower by
a thread waiting for one that was descheduled. Every word sits on its own cache line.
"""

from __future__ import annotations

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.core import cgutils
from numba.extending import intrinsic

from sootdem_cli.engine.jit import KERNEL

WORDS_PER_LINE = 8  # int64 words in a 64-byte cache line
SYNC_COUNT, SYNC_GENERATION, SYNC_ARRIVED, SYNC_VERDICT = (k * WORDS_PER_LINE for k in range(4))
SYNC_WORDS = 4 * WORDS_PER_LINE
VERDICT_PENDING, VERDICT_GO, VERDICT_ALONE = 0, 1, 2

# Pause spins before a waiting thread starts yielding (about 10-40 us: a barrier between two running threads
# is passed within a few hundred nanoseconds).
SPINS_BEFORE_YIELD = 1000
# Cycles (time-stamp counter, about 1e9 a second) a thread waits at the handshake for the others to arrive
# before it declares that they are not running beside it: a serialised region (one OpenMP thread, or a
# threading layer that ran the iterations one after the other) would otherwise wait forever at its first
# barrier.
HANDSHAKE_CYCLES = 200_000_000


def _word_pointer(context, builder, array_type, array, index):
    array_struct = context.make_array(array_type)(context, builder, array)
    return cgutils.get_item_pointer(context, builder, array_type, array_struct, [index])


def _word_and_values(context, builder, signature, args):
    """The pointer to array[index] of an intrinsic's (array, index, value...) and its values as int64."""
    ptr = _word_pointer(context, builder, signature.args[0], args[0], args[1])
    return ptr, [context.cast(builder, a, t, types.int64) for a, t in zip(args[2:], signature.args[2:])]


def _int64_array(array):
    return isinstance(array, types.Array) and array.dtype == types.int64 and array.ndim == 1


@intrinsic
def atomic_add(typingctx, array, index, value):
    """array[index] += value as one atomic operation; returns the old value."""
    if not _int64_array(array):
        return None

    def codegen(context, builder, signature, args):
        ptr, (addend,) = _word_and_values(context, builder, signature, args)
        return builder.atomic_rmw("add", ptr, addend, "seq_cst")
    return types.int64(array, index, value), codegen


@intrinsic
def atomic_load(typingctx, array, index):
    if not _int64_array(array):
        return None

    def codegen(context, builder, signature, args):
        return builder.load_atomic(_word_pointer(context, builder, signature.args[0], args[0], args[1]), "seq_cst", 8)
    return types.int64(array, index), codegen


@intrinsic
def atomic_store(typingctx, array, index, value):
    if not _int64_array(array):
        return None

    def codegen(context, builder, signature, args):
        ptr, (value,) = _word_and_values(context, builder, signature, args)
        builder.store_atomic(value, ptr, "seq_cst", 8)
        return context.get_dummy_value()
    return types.void(array, index, value), codegen


@intrinsic
def atomic_compare_swap(typingctx, array, index, expected, new):
    """Sets array[index] to ``new`` if it holds ``expected``, atomically; returns the value it held."""
    if not _int64_array(array):
        return None

    def codegen(context, builder, signature, args):
        ptr, (old, new_value) = _word_and_values(context, builder, signature, args)
        return builder.extract_value(builder.cmpxchg(ptr, old, new_value, "seq_cst", "seq_cst"), 0)
    return types.int64(array, index, expected, new), codegen


def _call_void(builder, name, return_type=ir.VoidType()):
    # An LLVM intrinsic or a C library function, by name: the cached machine code refers to it by symbol, so it
    # is resolved again in every process.
    builder.call(cgutils.get_or_insert_function(builder.module, ir.FunctionType(return_type, []), name), [])


@intrinsic
def cpu_pause(typingctx):
    def codegen(context, builder, signature, args):
        _call_void(builder, "llvm.x86.sse2.pause")
        return context.get_dummy_value()
    return types.void(), codegen


@intrinsic
def yield_cpu(typingctx):
    def codegen(context, builder, signature, args):
        _call_void(builder, "sched_yield", ir.IntType(32))
        return context.get_dummy_value()
    return types.void(), codegen


@intrinsic
def cycle_counter(typingctx):
    def codegen(context, builder, signature, args):
        fn = cgutils.get_or_insert_function(builder.module, ir.FunctionType(ir.IntType(64), []),
                                            "llvm.readcyclecounter")
        return builder.call(fn, [])
    return types.int64(), codegen


@njit(**KERNEL, inline="always")
def wait_a_little(spins):
    if spins < SPINS_BEFORE_YIELD:
        cpu_pause()
    else:
        yield_cpu()


@njit(**KERNEL, inline="always")
def barrier(sync, n_threads):
    """Returns once all ``n_threads`` threads have called it; every write before it is seen by every thread
    after it. The generation is read before arriving, so a thread that is released can never mistake the next
    barrier's release for its own."""
    generation = atomic_load(sync, SYNC_GENERATION)
    if atomic_add(sync, SYNC_COUNT, 1) == n_threads - 1:
        atomic_store(sync, SYNC_COUNT, 0)
        atomic_add(sync, SYNC_GENERATION, 1)
    else:
        spins = 0
        while atomic_load(sync, SYNC_GENERATION) == generation:
            wait_a_little(spins)
            spins += 1


@njit(**KERNEL, inline="always")
def join_team(sync, n_threads):
    """True when all ``n_threads`` threads of the region are running together, False (for every one of them)
    when they did not all arrive within HANDSHAKE_CYCLES. One verdict is reached by compare-and-swap, so a
    late thread cannot proceed while an early one gave up. ``sync`` is reset by new_sync before the region."""
    atomic_add(sync, SYNC_ARRIVED, 1)
    start = cycle_counter()
    spins = 0
    while True:
        verdict = atomic_load(sync, SYNC_VERDICT)
        if verdict != VERDICT_PENDING:
            return verdict == VERDICT_GO
        if atomic_load(sync, SYNC_ARRIVED) == n_threads:
            atomic_compare_swap(sync, SYNC_VERDICT, VERDICT_PENDING, VERDICT_GO)
        elif cycle_counter() - start > HANDSHAKE_CYCLES:
            atomic_compare_swap(sync, SYNC_VERDICT, VERDICT_PENDING, VERDICT_ALONE)
        else:
            wait_a_little(spins)
            spins += 1


@njit(**KERNEL, inline="always")
def reset_sync(sync):
    """Before a region starts (no thread is using the words)."""
    sync[SYNC_COUNT] = 0
    sync[SYNC_ARRIVED] = 0
    sync[SYNC_VERDICT] = VERDICT_PENDING


def new_sync() -> np.ndarray:
    return np.zeros(SYNC_WORDS, np.int64)
