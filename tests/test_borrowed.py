"""``borrowed``: uncounted views of a kernel's arrays, the same values, counts kept right."""

from __future__ import annotations

import numpy as np
import pytest
from numba import njit, types
from numba.core import cgutils
from numba.core.errors import TypingError
from numba.extending import intrinsic
from numba.typed import Dict

from soda.sim.borrowed import borrowed, flat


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


@njit
def _flat_write(q, k, v):
    f = flat(q)
    f[k] = v
    return f.shape[0], f.strides[0], _counted(f), f.sum()


def test_flat_is_an_uncounted_view_of_every_element_in_order():
    q = np.arange(12.0).reshape(3, 4)
    n, stride, counted, total = _flat_write(q, 6, 100.0)
    assert (n, stride, counted) == (12, 8, False)
    assert total == sum(range(12)) - 6 + 100.0
    assert q[1, 2] == 100.0  # row-major: element 6 is (1, 2), in the caller's array
    with pytest.raises(TypingError):  # not C-contiguous: no flat view of it
        _flat_write(q.T, 0, 0.0)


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
