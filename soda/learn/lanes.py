"""Four running sums of squared differences as one SIMD vector (plumbing for ``gng.sqdist``).

``gng.sqdist`` keeps four accumulators, component ``k`` going to accumulator ``k % 4``
(Sec. 2.1.3's distance; the order fixes every rounding, so a GNG's winner and the agents'
Top-n agree to the last bit). LLVM leaves those four scalar chains as they are: numba's code
for them is 4 subtractions, 4 multiplications and 4 additions per four components, one at a
time. ``add_lanes`` does the same arithmetic as one 4-wide vector operation each: lane ``j``
of the vector is accumulator ``j``, every lane's subtraction, product and sum are the same
IEEE operations in the same order (no fused multiply-add, no reassociation), so the result
is bit for bit the scalar one. At 180 components it is about 3x faster (docs/benchmarks.md,
"Four lanes as one vector"). No library does this: numba has no vector type, and a NumPy call
per distance costs more than the distance.
"""

from __future__ import annotations

from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic

_F64 = ir.DoubleType()
_V4 = ir.VectorType(_F64, 4)
_I32 = ir.IntType(32)


@intrinsic
def add_lanes(typingctx, w, y, start, stop, acc):
    """``acc`` (four floats) plus, for ``k`` in ``[start, stop)``, ``(w[k] - y[k])^2`` added
    to ``acc[(k - start) % 4]``, four components at a time in one vector; ``stop - start``
    must be a multiple of 4 (the caller's loop bounds; nothing is checked). ``w`` and ``y``:
    1-D float64 arrays of any layout (contiguous ones are loaded as vectors, others
    component by component)."""
    f64_array = (
        isinstance(w, types.Array)
        and isinstance(y, types.Array)
        and w.ndim == 1
        and y.ndim == 1
        and w.dtype == types.float64
        and y.dtype == types.float64
    )
    four = types.UniTuple(types.float64, 4)
    if not (f64_array and isinstance(start, types.Integer) and isinstance(stop, types.Integer)):
        return None
    if not (isinstance(acc, types.UniTuple) and acc.count == 4 and acc.dtype == types.float64):
        return None
    sig = four(w, y, types.intp, types.intp, four)

    def codegen(context, builder, signature, args):
        w_arr = context.make_array(signature.args[0])(context, builder, args[0])
        y_arr = context.make_array(signature.args[1])(context, builder, args[1])
        k0, k1, packed = args[2], args[3], args[4]
        intp = k0.type
        vec = ir.Constant(_V4, ir.Undefined)
        for j in range(4):
            vec = builder.insert_element(
                vec, builder.extract_value(packed, j), ir.Constant(_I32, j)
            )
        total = cgutils.alloca_once_value(builder, vec)

        def load4(arr, layout, k):
            if layout == "C":
                ptr = builder.gep(arr.data, [k])
                return builder.load(builder.bitcast(ptr, _V4.as_pointer()), align=8)
            stride = builder.extract_value(arr.strides, 0)
            base = builder.ptrtoint(arr.data, intp)
            out = ir.Constant(_V4, ir.Undefined)
            for j in range(4):
                kj = builder.add(k, ir.Constant(intp, j))
                addr = builder.add(base, builder.mul(kj, stride))
                val = builder.load(builder.inttoptr(addr, _F64.as_pointer()))
                out = builder.insert_element(out, val, ir.Constant(_I32, j))
            return out

        count = builder.sdiv(builder.sub(k1, k0), ir.Constant(intp, 4))
        with cgutils.for_range(builder, count) as loop:
            k = builder.add(k0, builder.mul(loop.index, ir.Constant(intp, 4)))
            d = builder.fsub(load4(w_arr, w.layout, k), load4(y_arr, y.layout, k))
            builder.store(builder.fadd(builder.load(total), builder.fmul(d, d)), total)
        result = builder.load(total)
        lanes = [builder.extract_element(result, ir.Constant(_I32, j)) for j in range(4)]
        return context.make_tuple(builder, signature.return_type, lanes)

    return sig, codegen
