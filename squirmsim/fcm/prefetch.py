"""A software prefetch for the gathers' grid reads (LLVM's llvm.prefetch, from Numba).

A gather of a support that is not in cache waits on each line of it in turn: the loop
body of one line (17 points of three components for the fast method's squirmers) fills
the processor's reorder window, so the next line's loads issue only when this one's
arrive. Asking for a line a couple of lines early overlaps those waits. A prefetch reads
nothing into the arithmetic, so the sums, and their bits, are unchanged.
"""

from __future__ import annotations

from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic

_I8P = ir.IntType(8).as_pointer()
# LLVM names the intrinsic by its pointer type: "ptr" (opaque pointers, LLVM >= 15) or i8*
_NAME = "llvm.prefetch.p0" if str(_I8P) == "ptr" else "llvm.prefetch.p0i8"


@intrinsic
def prefetch4(typingctx, arr, i0, i1, i2, i3):
    """Prefetch arr[i0, i1, i2, i3] (a 4-D array, indices in range) for reading."""
    sig = types.void(arr, i0, i1, i2, i3)

    def codegen(context, builder, signature, args):
        aryty = signature.args[0]
        ary = context.make_array(aryty)(context, builder, args[0])
        idx = [context.cast(builder, v, t, types.intp) for v, t in zip(args[1:], signature.args[1:])]
        ptr = cgutils.get_item_pointer(context, builder, aryty, ary, idx, wraparound=False)
        i32 = ir.IntType(32)
        fnty = ir.FunctionType(ir.VoidType(), [_I8P, i32, i32, i32])
        fn = cgutils.get_or_insert_function(builder.module, fnty, _NAME)
        # read (0), keep in all cache levels (3), data cache (1)
        builder.call(fn, [builder.bitcast(ptr, _I8P), ir.Constant(i32, 0), ir.Constant(i32, 3), ir.Constant(i32, 1)])
        return context.get_dummy_value()

    return sig, codegen
