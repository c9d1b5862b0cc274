"""Does a high-level action funnel the robot to a distinctive state? (Sec. 3.1 step 5, 6.2)

The HC step of an A1 action exists to remove the uncertainty TF leaves about where the
robot is (Sec. 6.2). These statistics, counted over every high-level action a navigation
agent finished (an action cut off by the goal or the time-out is not counted), say whether
it does. With ``w0`` the winner when the action began, ``w1`` the winner when it ended,
``c`` the compass sector when it began and ``a`` the action:

    end_spread_m        = sum_g n_g rms_g / sum_g n_g over groups g = (w0, a, c) with n_g >= 2,
                          rms_g = sqrt(mean_k ||p_k - mean_g p||^2) over the action ends p_k
    tf_end_spread_m     = the same with p_k the end of the TF part (A1: where HC began)
    null_action_rate    = #(w1 == w0) / #actions      (the action came back to where it began)
    ping_pong_rate      = #(w2 == w0 != w1) / #pairs  over consecutive actions w0 -> w1 -> w2
                          of one episode
    hc_winner_change_rate = #(HC_k ended with winner != k) / #HC steps (A1 only)

(``rms_g`` is the root-mean-square distance of the end points from their mean, in metres:
the spread of where "the same action from the same distinctive state" leaves the robot.)
Everything is kept as sums, so an agent's checkpoint holds a few numbers per group and a
resumed run counts exactly as an unbroken one.

Comparing two conditions (A1 against TF-only, Sec. 6.2): each one's ``end_spread_m`` weights
the groups by its *own* action counts, so it mixes how tight each group's ends are with how
often the policy takes each action. A learned A1 agent repeats long corridor actions, whose
ends spread widely, a TF agent takes short ones: the two numbers can order the conditions
the other way from every group's spread. ``shared_weight_spreads`` compares like with like:

    over the groups g with n_g >= 2 in both conditions A and B, w_g = n_g(A) + n_g(B),
    spread(C) = sum_g w_g rms_g(C) / sum_g w_g     (C = A, B; the same weights for both)
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

STAT_DEFINITIONS = {
    "end_spread_m": "over groups (start winner, action, start compass) with >= 2 finished "
    "A1/TF actions, the group-size-weighted mean of the RMS distance (m) of the actions' end "
    "points from their mean (soda.learn.action_stats)",
    "tf_end_spread_m": "the same for the end points of the TF part (A1: where HC began)",
    "null_action_rate": "finished A1/TF actions that ended on the winner they began on, over "
    "all finished actions",
    "ping_pong_rate": "consecutive action pairs w0 -> w1 -> w2 of an episode with w2 = w0 != "
    "w1, over all such pairs",
    "hc_winner_change_rate": "HC steps of A1 actions that ended on another winner than the "
    "unit they climbed, over all finished HC steps",
}


def _rms(n: int, sx: float, sy: float, sq: float) -> float:
    """RMS distance of ``n`` points from their mean, from their sums."""
    mx, my = sx / n, sy / n
    return math.sqrt(max(sq / n - mx * mx - my * my, 0.0))


_END, _TF_END = 0, 3
"""Columns of ``ActionStats``'s sums: (sum x, sum y, sum x^2 + y^2) of the ends, then of
the TF-part ends."""


@dataclass(eq=False)  # arrays inside: compare ``to_json()``
class ActionStats:
    """The funnelling statistics of one agent (module docstring); ``add`` each finished
    action, ``end_episode`` between episodes.

    The groups' sums are rows of arrays (``_n``, ``_sums``), in order of each group's first
    action (``_rows``: group -> row), so that a compiled episode's actions are added in one
    vectorised call (``add_rows``) with the same additions, in the same order, as ``add``."""

    actions: int = 0
    null_actions: int = 0
    pairs: int = 0
    ping_pongs: int = 0
    hc_runs: int = 0
    hc_winner_changes: int = 0
    _rows: dict[tuple[int, int, int], int] = field(default_factory=dict)
    _n: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    _sums: np.ndarray = field(default_factory=lambda: np.zeros((0, 6)))
    _last: tuple[int, int] | None = None  # (w0, w1) of the episode's previous action
    # ``add_rows``'s index of ``_rows``: a dense table of the groups' rows (-1: none) over
    # its span of units x actions x compass sectors, and how many groups it covers
    # (plumbing: a lookup per action without a Python loop)
    _index: tuple[np.ndarray, np.ndarray, int] = field(
        default_factory=lambda: (np.full(1, -1, np.int32), np.ones(3, np.int64), 0)
    )

    def _row(self, key: tuple[int, int, int]) -> int:
        """The row of group ``key``, added (zero sums) if new."""
        r = self._rows.get(key)
        if r is None:
            r = self._rows[key] = len(self._rows)
            self._reserve(r + 1)
        return r

    def _reserve(self, n: int) -> None:
        """Room for ``n`` groups' sums (capacity grows by doubling)."""
        have = self._n.shape[0]
        if n > have:
            cap = max(8, 2 * have, n)
            self._n = np.concatenate([self._n, np.zeros(cap - have, np.int64)])
            self._sums = np.concatenate([self._sums, np.zeros((cap - have, 6))])

    def add(
        self,
        w0: int,
        action: int,
        compass: int,
        w1: int,
        end_xy: tuple[float, float],
        tf_end_xy: tuple[float, float],
        hc: tuple[int, int] | None = None,
    ) -> None:
        """One finished action: winners, action, start compass, end points; ``hc`` the HC
        step's (climbed unit, final winner) for A1."""
        self.actions += 1
        self.null_actions += int(w1 == w0)
        if self._last is not None and self._last[1] == w0:
            self.pairs += 1
            self.ping_pongs += int(w1 == self._last[0] and w0 != w1)
        self._last = (w0, w1)
        r = self._row((int(w0), int(action), int(compass)))
        self._n[r] += 1
        sums = self._sums[r]
        for col, (x, y) in ((_END, end_xy), (_TF_END, tf_end_xy)):
            sums[col] += x
            sums[col + 1] += y
            sums[col + 2] += x * x + y * y
        if hc is not None:
            self.hc_runs += 1
            self.hc_winner_changes += int(hc[0] != hc[1])

    def groups(self) -> list[tuple[tuple[int, int, int], int, np.ndarray]]:
        """``(group, n, sums)`` of every group, in order of its first action."""
        return [(k, int(self._n[r]), self._sums[r]) for k, r in self._rows.items()]

    def group_spreads(self) -> list[list[float]]:
        """``[w0, action, compass, n, rms of the ends, rms of the TF-part ends]`` of every
        group with ``n >= 2`` (what ``shared_weight_spreads`` reads)."""
        return [
            [*k, n, _rms(n, *(float(v) for v in s[:3])), _rms(n, *(float(v) for v in s[3:]))]
            for k, n, s in self.groups()
            if n >= 2
        ]

    def end_episode(self) -> None:
        """Consecutive pairs do not span episodes (nor an action cut off in between)."""
        self._last = None

    def add_rows(self, rows: np.ndarray, with_hc: bool) -> None:
        """``add`` for each finished action of a compiled episode, ``end_episode`` for each
        one cut off, in order, vectorised (plumbing: ``np.add.at`` adds each row's values to
        its group in row order, so the sums are ``add``'s to the bit). A row is ``(w0,
        action, compass, w1, end x, end y, TF end x, TF end y, HC unit, HC's last winner,
        finished)`` (``nav_kernels._options_episode``'s ``stats``)."""
        R = np.asarray(rows, np.float64).reshape(-1, 11)
        if R.shape[0] == 0:
            return
        if (R[:, :3] < 0).any():  # before anything is counted
            bad = R[(R[:, :3] < 0).any(axis=1)][0, :3].tolist()
            raise ValueError(f"action_stats: a negative unit, action or compass in {bad}")
        done = R[:, 10] != 0.0
        F = R[done]
        n = F.shape[0]
        rows_idx = self._rows_of(F[:, :3].astype(np.int64)) if n else None  # may refuse
        w0, w1 = R[:, 0].astype(np.int64), R[:, 3].astype(np.int64)
        # the action before each one, within a stretch of finished actions (or the carried one)
        prev_ok = np.r_[self._last is not None, done[:-1]] & done
        p0 = np.r_[self._last[0] if self._last else -1, w0[:-1]]
        p1 = np.r_[self._last[1] if self._last else -1, w1[:-1]]
        pair = prev_ok & (p1 == w0)
        self.pairs += int(pair.sum())
        self.ping_pongs += int((pair & (w1 == p0) & (w0 != w1)).sum())
        self._last = (int(w0[-1]), int(w1[-1])) if done[-1] else None
        self.actions += n
        self.null_actions += int((w1[done] == w0[done]).sum())
        if with_hc:
            self.hc_runs += n
            self.hc_winner_changes += int((F[:, 8] != F[:, 9]).sum())
        if n == 0:
            return
        np.add.at(self._n, rows_idx, 1)
        for col, cx, cy in ((_END, 4, 5), (_TF_END, 6, 7)):
            x, y = F[:, cx], F[:, cy]
            np.add.at(self._sums[:, col], rows_idx, x)
            np.add.at(self._sums[:, col + 1], rows_idx, y)
            np.add.at(self._sums[:, col + 2], rows_idx, x * x + y * y)

    def _rows_of(self, k: np.ndarray) -> np.ndarray:
        """The rows of groups ``k`` (m, 3), the new ones added in order of first action, as
        ``_row`` one action at a time would add them, through a dense table of the groups'
        rows (``_index``), rebuilt from ``_rows`` when ``_row`` added groups since or ``k``
        lies outside it."""
        lut, span, covered = self._index
        top = k.max(axis=0) + 1
        if covered != len(self._rows) or (top > span).any():
            known = np.array(list(self._rows), np.int64).reshape(-1, 3)
            span = np.maximum(top, known.max(axis=0, initial=0) + 1)
            span[0] = max(8, 1 << int(span[0] - 1).bit_length())  # units: room to grow
            if int(np.prod(span)) > _TABLE_MAX:
                raise ValueError(
                    f"action_stats: groups up to unit {int(span[0]) - 1}, action "
                    f"{int(span[1]) - 1}, compass {int(span[2]) - 1} need a table of "
                    f"{int(np.prod(span)):,} rows, over the {_TABLE_MAX:,} allowed"
                )
            lut = np.full(int(np.prod(span)), -1, np.int32)
            lut[_code(known, span)] = np.fromiter(self._rows.values(), np.int64, len(known))
        code = _code(k, span)
        out = lut[code]
        miss = out < 0
        if miss.any():
            new_codes, first = np.unique(code[miss], return_index=True)
            order = np.argsort(first, kind="stable")  # the new groups in order of first action
            start = len(self._rows)
            lut[new_codes[order]] = np.arange(start, start + order.shape[0])
            keys = k[miss][first[order]].tolist()
            self._rows.update(zip(map(tuple, keys), range(start, start + len(keys))))
            self._reserve(len(self._rows))
            out[miss] = lut[code[miss]]
        self._index = (lut, span, len(self._rows))
        return out

    def summary(self) -> dict[str, float | None]:
        """The rates and spreads (None where nothing was counted)."""
        return {
            "end_spread_m": self._weighted_spread(_END),
            "tf_end_spread_m": self._weighted_spread(_TF_END),
            "null_action_rate": _rate(self.null_actions, self.actions),
            "ping_pong_rate": _rate(self.ping_pongs, self.pairs),
            "hc_winner_change_rate": _rate(self.hc_winner_changes, self.hc_runs),
            "finished_actions": float(self.actions),
        }

    def _weighted_spread(self, col: int) -> float | None:
        num = den = 0.0
        for _, n, s in self.groups():
            if n >= 2:
                num += n * _rms(n, *(float(v) for v in s[col : col + 3]))
                den += n
        return num / den if den else None

    def to_json(self) -> dict[str, Any]:
        def groups(col: int) -> list[list[float]]:
            return [[*k, n, *(float(v) for v in s[col : col + 3])] for k, n, s in self.groups()]

        return {
            "counts": [
                self.actions,
                self.null_actions,
                self.pairs,
                self.ping_pongs,
                self.hc_runs,
                self.hc_winner_changes,
            ],
            "end": groups(_END),
            "tf_end": groups(_TF_END),
        }

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> ActionStats:
        out = cls(*(int(v) for v in d["counts"]))
        tf_end = {(int(r[0]), int(r[1]), int(r[2])): r[4:7] for r in d["tf_end"]}
        ends = [(int(r[0]), int(r[1]), int(r[2])) for r in d["end"]]
        if set(ends) != set(tf_end):
            raise ValueError(
                "action_stats: 'end' and 'tf_end' must list the same groups (every finished "
                f"action adds to both); they differ in {sorted(set(ends) ^ set(tf_end))[:5]}"
            )
        if any(v < 0 for key in ends for v in key):
            raise ValueError(
                "action_stats: a group's unit, action and compass must not be negative, got "
                f"{next(key for key in ends if min(key) < 0)}"
            )
        for r in d["end"]:
            key = (int(r[0]), int(r[1]), int(r[2]))
            g = out._row(key)
            out._n[g] = int(r[3])
            out._sums[g] = [*r[4:7], *tf_end[key]]
        return out


_TABLE_MAX = 1 << 24
"""Entries of ``ActionStats``'s group table at most (64 MB): unit ids below about 500,000
with 4 actions and 8 compass sectors; a thesis-sized GNG's ids are in the hundreds."""


def _code(k: np.ndarray, span: np.ndarray) -> np.ndarray:
    """The index of each group ``(w0, action, compass)`` (rows of ``k``) in a dense table of
    ``span`` (3,) units x actions x compass sectors."""
    return (k[:, 0] * span[1] + k[:, 1]) * span[2] + k[:, 2]


def _rate(k: int, n: int) -> float | None:
    return k / n if n else None


def pool_group_spreads(
    agents: Iterable[Sequence[Sequence[float]]],
) -> dict[tuple[int, int, int], tuple[int, float, float]]:
    """Several agents' ``ActionStats.group_spreads`` rows of one condition, per group: the
    actions over the agents and the count-weighted mean of their within-agent RMS (end, TF
    part). The spread stays within an agent, as in ``end_spread_m``."""
    acc: dict[tuple[int, int, int], list[float]] = {}
    for rows in agents:
        for w0, a, c, n, end, tf in rows:
            t = acc.setdefault((int(w0), int(a), int(c)), [0, 0.0, 0.0])
            t[0] += int(n)
            t[1] += n * end
            t[2] += n * tf
    return {k: (int(n), e / n, t / n) for k, (n, e, t) in acc.items()}


def shared_weight_spreads(
    a: Mapping[tuple[int, int, int], tuple[int, float, float]],
    b: Mapping[tuple[int, int, int], tuple[int, float, float]],
) -> dict[str, float | int] | None:
    """Condition ``a``'s and ``b``'s end spreads over their common groups with the same
    weights (module docstring), from ``pool_group_spreads``: ``a``/``b`` (ends), ``a_tf``/
    ``b_tf`` (TF-part ends), ``groups``; None without a common group."""
    common = [k for k in a if k in b]
    w = {k: a[k][0] + b[k][0] for k in common}
    total = sum(w.values())
    if not total:
        return None

    def mean(d: Mapping[tuple[int, int, int], tuple[int, float, float]], i: int) -> float:
        return sum(w[k] * d[k][i] for k in common) / total

    return {
        "a": mean(a, 1),
        "a_tf": mean(a, 2),
        "b": mean(b, 1),
        "b_tf": mean(b, 2),
        "groups": len(common),
    }
