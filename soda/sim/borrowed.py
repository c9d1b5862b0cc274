"""``borrowed(x)``: the arrays of ``x`` (an array, or a tuple of arrays and other values,
nested) without their reference counts, for the hot loops of the compiled kernels.

numba counts the references of every array it passes into a compiled call or unpacks from
a tuple, with an atomic add and subtract on the array's *meminfo* (``NRT_incref`` /
``NRT_decref``). A primitive step of an options agent passes the world's 25 arrays to the
simulator's step, and the percept's and the learners' arrays to theirs, so those atomics
were 18 % of a TF agent's time (``perf``, 91 units, 16 agents; docs/benchmarks.md). An
array view whose meminfo is null is one numba does not count: ``NRT_incref(NULL)`` returns
at once. ``borrowed`` makes such views, once per kernel call (an episode, a rollout, a GNG
training chunk), of arrays the caller keeps alive for as long as the views are used (the
kernel's own arguments: Python holds them until the call returns). The values are the same
arrays, so results do not change.

``flat(a)`` is the same for a C-contiguous array's flat view (``a.reshape(-1)``, which
numba computes through a C helper on every call: 0.5 % of an A1 agent's time when the option
runs took their Q tables' flat views so).

No numba API makes an uncounted view (``numba.carray`` needs a raw pointer, which a kernel
cannot take from an array), hence this intrinsic. Never return a borrowed array to Python
or keep it beyond the call that made it: nothing keeps its memory alive.
"""

from __future__ import annotations

from numba import types
from numba.core import cgutils
from numba.extending import intrinsic
from numba.np.arrayobj import populate_array


def _borrow(context, builder, ty, val):
    """The LLVM value of ``val`` (numba type ``ty``) with every array's meminfo and parent
    set to null; other values keep (and get) a counted reference, as the result owns one."""
    if isinstance(ty, types.Array):
        src = context.make_array(ty)(context, builder, value=val)
        dst = context.make_array(ty)(context, builder)
        for name in ("nitems", "itemsize", "data", "shape", "strides"):
            setattr(dst, name, getattr(src, name))
        dst.meminfo = cgutils.get_null_value(dst.meminfo.type)
        dst.parent = cgutils.get_null_value(dst.parent.type)
        return dst._getvalue()
    if isinstance(ty, types.BaseTuple):
        items = [
            _borrow(context, builder, t, builder.extract_value(val, i)) for i, t in enumerate(ty)
        ]
        return context.make_tuple(builder, ty, items)
    context.nrt.incref(builder, ty, val)
    return val


@intrinsic
def borrowed(typingctx, x):
    """``x`` with its arrays as uncounted views (module docstring); same type, same values."""

    def codegen(context, builder, sig, args):
        return _borrow(context, builder, sig.args[0], args[0])

    return x(x), codegen


@intrinsic
def flat(typingctx, a):
    """The C-contiguous array ``a`` as an uncounted 1-D view of all its elements (``a.
    reshape(-1)``, computed without a call); as ``borrowed``, for the call that made it."""
    if not (isinstance(a, types.Array) and a.layout == "C"):
        return None
    out = a.copy(ndim=1, layout="C")

    def codegen(context, builder, sig, args):
        src = context.make_array(sig.args[0])(context, builder, value=args[0])
        dst = context.make_array(sig.return_type)(context, builder)
        populate_array(
            dst,
            data=src.data,
            shape=[src.nitems],
            strides=[src.itemsize],
            itemsize=src.itemsize,
            meminfo=None,
        )
        return dst._getvalue()

    return out(a), codegen
