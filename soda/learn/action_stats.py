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


@dataclass
class _Spread:
    """Sums of end points of one group: n, sum x, sum y, sum (x^2 + y^2)."""

    n: int = 0
    sx: float = 0.0
    sy: float = 0.0
    sq: float = 0.0

    def add(self, x: float, y: float) -> None:
        self.n += 1
        self.sx += x
        self.sy += y
        self.sq += x * x + y * y

    def rms(self) -> float:
        mx, my = self.sx / self.n, self.sy / self.n
        return math.sqrt(max(self.sq / self.n - mx * mx - my * my, 0.0))


@dataclass
class ActionStats:
    """The funnelling statistics of one agent (module docstring); ``add`` each finished
    action, ``end_episode`` between episodes."""

    actions: int = 0
    null_actions: int = 0
    pairs: int = 0
    ping_pongs: int = 0
    hc_runs: int = 0
    hc_winner_changes: int = 0
    end: dict[tuple[int, int, int], _Spread] = field(default_factory=dict)
    tf_end: dict[tuple[int, int, int], _Spread] = field(default_factory=dict)
    _last: tuple[int, int] | None = None  # (w0, w1) of the episode's previous action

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
        key = (int(w0), int(action), int(compass))
        self.end.setdefault(key, _Spread()).add(*end_xy)
        self.tf_end.setdefault(key, _Spread()).add(*tf_end_xy)
        if hc is not None:
            self.hc_runs += 1
            self.hc_winner_changes += int(hc[0] != hc[1])

    def group_spreads(self) -> list[list[float]]:
        """``[w0, action, compass, n, rms of the ends, rms of the TF-part ends]`` of every
        group with ``n >= 2`` (what ``shared_weight_spreads`` reads)."""
        return [[*k, s.n, s.rms(), self.tf_end[k].rms()] for k, s in self.end.items() if s.n >= 2]

    def end_episode(self) -> None:
        """Consecutive pairs do not span episodes (nor an action cut off in between)."""
        self._last = None

    def add_rows(self, rows: Iterable[Sequence[float]], with_hc: bool) -> None:
        """``add`` for each finished action of a compiled episode, ``end_episode`` for each
        one cut off, in order (plumbing: the same sums in the same order, one call). A row
        is ``(w0, action, compass, w1, end x, end y, TF end x, TF end y, HC unit, HC's last
        winner, finished)`` (``nav_kernels._options_episode``'s ``stats``)."""
        end, tf_end = self.end, self.tf_end
        last = self._last
        n = nulls = pairs = pings = hc_changes = 0
        for w0f, a, c, w1f, ex, ey, tx, ty, hc_unit, hc_last, done in rows:
            if not done:
                last = None
                continue
            w0, w1 = int(w0f), int(w1f)
            n += 1
            nulls += w1 == w0
            if last is not None and last[1] == w0:
                pairs += 1
                pings += w1 == last[0] and w0 != w1
            last = (w0, w1)
            key = (w0, int(a), int(c))
            for groups, x, y in ((end, ex, ey), (tf_end, tx, ty)):
                sp = groups.get(key)
                if sp is None:
                    sp = groups[key] = _Spread()
                sp.n += 1
                sp.sx += x
                sp.sy += y
                sp.sq += x * x + y * y
            hc_changes += hc_unit != hc_last
        self._last = last
        self.actions += n
        self.null_actions += nulls
        self.pairs += pairs
        self.ping_pongs += pings
        if with_hc:
            self.hc_runs += n
            self.hc_winner_changes += hc_changes

    def summary(self) -> dict[str, float | None]:
        """The rates and spreads (None where nothing was counted)."""
        return {
            "end_spread_m": _weighted_spread(self.end),
            "tf_end_spread_m": _weighted_spread(self.tf_end),
            "null_action_rate": _rate(self.null_actions, self.actions),
            "ping_pong_rate": _rate(self.ping_pongs, self.pairs),
            "hc_winner_change_rate": _rate(self.hc_winner_changes, self.hc_runs),
            "finished_actions": float(self.actions),
        }

    def to_json(self) -> dict[str, Any]:
        def groups(d: dict[tuple[int, int, int], _Spread]) -> list[list[float]]:
            return [[*k, s.n, s.sx, s.sy, s.sq] for k, s in d.items()]

        return {
            "counts": [
                self.actions,
                self.null_actions,
                self.pairs,
                self.ping_pongs,
                self.hc_runs,
                self.hc_winner_changes,
            ],
            "end": groups(self.end),
            "tf_end": groups(self.tf_end),
        }

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> ActionStats:
        def groups(rows: list[list[float]]) -> dict[tuple[int, int, int], _Spread]:
            return {
                (int(r[0]), int(r[1]), int(r[2])): _Spread(int(r[3]), r[4], r[5], r[6])
                for r in rows
            }

        out = cls(*(int(v) for v in d["counts"]))
        out.end = groups(d["end"])
        out.tf_end = groups(d["tf_end"])
        return out


def _weighted_spread(groups: Mapping[Any, _Spread]) -> float | None:
    num = den = 0.0
    for s in groups.values():
        if s.n >= 2:
            num += s.n * s.rms()
            den += s.n
    return num / den if den else None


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
