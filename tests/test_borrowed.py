"""``borrowed``: uncounted views of a kernel's arrays, the same values, counts kept right."""

from __future__ import annotations

import numpy as np
from numba import njit, types
from numba.core import cgutils
from numba.extending import intrinsic
from numba.typed import Dict

from soda.sim.borrowed import borrowed


@intrinsic
def _counted(typingctx, arr):
    """Whether ``arr`` has a meminfo (numba counts its references)."""

    def codegen(context, builder, sig, args):
        mi = context.make_array(sig.args[0])(context, builder, value=args[0]).meminfo
        return builder.icmp_unsigned("!=", mi, cgutils.get_null_value(mi.type))

    return types.boolean(arr), codegen


@njit
def _counts_before_and_after(a):
    return _counted(a), _counted(borrowed(a)), _counted(borrowed((1.0, (a,)))[1][0])


@njit
def _sum_and_write(t):
    a, (b, x), c = borrowed(t)
    b[0] += 1
    return a.sum() + b.sum() + x + c.sum()


@njit
def _look_up(t):
    d, y = borrowed(t)
    return d[3] + y[1]


def test_borrowed_views_are_uncounted():
    assert _counts_before_and_after(np.zeros(4)) == (True, False, False)


def test_borrowed_views_read_and_write_the_same_memory():
    a, b, c = np.arange(5.0), np.arange(3), np.ones((2, 2))
    assert _sum_and_write((a, (b, 2.5), c)) == 10.0 + (1 + 1 + 2) + 2.5 + 4.0
    assert b.tolist() == [1, 1, 2]  # the write went to the caller's array


def test_other_members_keep_their_counts():
    """A typed Dict in a borrowed tuple is counted as usual: after many calls its count is
    what it was (one more per call would keep it alive for ever, one fewer free it early)."""
    d = Dict.empty(types.int64, types.float64)
    d[3] = 2.0
    y = np.arange(4.0)
    count = d._opaque.refcount  # the Dict's meminfo
    for _ in range(100):
        assert _look_up((d, y)) == 3.0
    assert d._opaque.refcount == count
