"""A software prefetch of one row of an array, for compiled loops whose next rows are known ahead but are not
in a stream the CPU's own prefetchers follow (numba has no prefetch of its own, so it is an ``@intrinsic`` on
LLVM's ``llvm.prefetch``). A hint only: it loads nothing into a register and changes no result."""

from __future__ import annotations

from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic

# Bring the row toward every cache level (locality 3) as data (cache type 1), for reading (0).
_READ, _KEEP_EVERYWHERE, _DATA = 0, 3, 1


@intrinsic
def prefetch_row(typingctx, array, row):
    """Ask the CPU to start loading the cache line of array[row, 0, ...] into its caches (a row of three
    float64 may straddle two lines; the second is left to the hardware)."""
    if not isinstance(array, types.Array) or not isinstance(row, types.Integer):
        return None

    def codegen(context, builder, signature, args):
        array_type = signature.args[0]
        array_struct = context.make_array(array_type)(context, builder, args[0])
        index = context.cast(builder, args[1], signature.args[1], types.intp)
        zero = context.get_constant(types.intp, 0)
        pointer = cgutils.get_item_pointer(context, builder, array_type, array_struct,
                                           [index] + [zero] * (array_type.ndim - 1))
        byte_pointer = ir.IntType(8).as_pointer()
        function = cgutils.get_or_insert_function(
            builder.module, ir.FunctionType(ir.VoidType(), [byte_pointer] + [ir.IntType(32)] * 3),
            "llvm.prefetch.p0")
        constants = [ir.Constant(ir.IntType(32), c) for c in (_READ, _KEEP_EVERYWHERE, _DATA)]
        builder.call(function, [builder.bitcast(pointer, byte_pointer)] + constants)
        return context.get_dummy_value()

    return types.void(array, row), codegen
