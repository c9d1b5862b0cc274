"""Tabular Sarsa(lambda) over hashed states, with the SMDP form for options (Sec. 2.1.2).

Every learner of SODA is this one algorithm (Sutton & Barto 1998, Sec. 7.5, Fig. 7.11): the
TF options (Sec. 3.3) and HC options (Sec. 3.4) over Top-n states, and navigation over A0 or
A1 (Ch. 6). States are any hashable value (Top-n tuples of unit ids, Sec. 3.2); a state gets
a row of ``Q`` the first time it is visited, so memory grows with visited states only.

One backup, for the transition ``(s, a) -> r -> (s', a')`` (thesis eq. 2.5-2.8):

    delta    = r + gamma Q(s', a') - Q(s, a)        (``= r - Q(s, a)`` if s' is terminal)
    e(s, a)  = 1                                    (replacing trace, eq. 2.7)
    Q(x, b) += alpha delta e(x, b)                  for every traced pair (x, b)  (eq. 2.8)
    e(x, b) *= gamma lambda                         for every traced pair         (eq. 2.6)

This is the order of Sutton & Barto's Fig. 7.11 (delta first, then the trace, then the sweep
that updates Q and decays e). The thesis writes the decay (2.6) first and by ``lambda``
alone: decaying at the end of step t is decaying at the start of step t + 1, and with
``gamma = 1`` (TF, navigation) ``gamma lambda = lambda`` (spec section 3).

*Replacing* traces (Singh & Sutton 1996; S&B 1998 Sec. 7.8): ``e(s_t, a_t)`` is set to 1,
not incremented. The traces of the *other* actions of ``s_t`` are kept and decay as usual:
this is the replacing trace of S&B Sec. 7.8 applied to state-action pairs, and eq. 2.7 only
touches ``(s_t, a_t)``; the variant that also zeroes ``e(s_t, a)`` for ``a != a_t`` is not
used. ``replacing=False`` gives accumulating traces, ``e(s_t, a_t) += 1`` (S&B eq. 7.5),
used by the tests to tell the two apart.

Options, SMDP form (eq. 2.9-2.10; Precup 2000). An option ``o`` started in ``s_t`` that ran
``tau`` primitive steps is one step of the learner above with

    rho = sum_{i=0}^{tau-1} gamma^i r_{t+i+1}                         (eq. 2.9)
    delta = rho + gamma^tau Q(s_{t+tau}, o_{t+tau}) - Q(s_t, o_t)     (eq. 2.10)

and traces decaying by ``gamma^tau lambda`` (spec section 3): pass ``reward = rho`` and
``discount = gamma**tau`` to ``SarsaLambda.update`` (``smdp_return`` computes both). A
primitive action is the option with ``tau = 1``, which gives back the equations above.

Exploration (Sec. 2.1.2): epsilon-greedy with the annealed rate

    eps(t) = eps_inf + (eps_0 - eps_inf) 2^(-t / half_life)

where ``t`` is the agent's clock ``steps``: the number of ``select`` calls that advanced it.
With probability ``eps(t)`` the action is uniform over all ``n_actions`` (the greedy one
included, as in S&B); otherwise it is ``argmax_a Q(s, a)``, ties broken uniformly at random.
Optimistic initialisation (HC options, Sec. 5.2): a new row starts at ``q_init``.

Implementation (plumbing, skippable):

- ``Q`` is one ``(capacity, n_actions)`` float64 array that doubles when full; a dict maps a
  state to its row. A pair ``(row, action)`` is addressed by its flat index
  ``row * n_actions + action``, which survives the growth.
- Traces are sparse: the flat indices ``tk`` and values ``tu`` of the live traces, in
  order of last visit, pruned below ``trace_threshold`` after every decay, so a step costs
  O(live traces), about ``log(threshold) / log(gamma lambda)`` (88 for 0.9 and 1e-4), never
  O(states). To make the decay O(1) they store ``u = e / scale`` and the decay multiplies
  the one float ``scale``; the sweep of eq. 2.8 is ``Q[k] += (alpha delta scale) * u`` for
  every live ``k``. With replacing traces the order of last visit is also increasing order
  of ``e`` (every trace decays by the same factor), so pruning drops from the front only.
  One compiled function, ``backup``, does the whole update; the compiled A0 navigation
  episode calls it too.
- A terminal backup (``a_next=None``) ends the episode and clears the traces, so a missing
  ``start_episode`` cannot leak credit into the next episode. Traces are not saved.
"""

from __future__ import annotations

import math
from collections.abc import Hashable, Sequence
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np
from numba import njit

import soda
from soda.learn.saved import read_pair, write_pair

FORMAT_NAME = "soda-sarsa"
FORMAT_VERSION = 1

_INITIAL_ROWS = 64
_INITIAL_TRACES = 128
# Renormalise the lazily-decayed traces before ``1 / scale`` can overflow (plumbing).
_MIN_SCALE = 1e-150


class SarsaFormatError(ValueError):
    """A saved Sarsa(lambda) table that cannot be used; says why."""


@dataclass(frozen=True)
class SarsaParams:
    """Sarsa(lambda) parameters. Defaults are the TF options' (Sec. 5.1) except epsilon.

    TF options (Sec. 5.1): ``alpha 0.1, gamma 1.0, lambda 0.9, eps 1.0 -> 0.001, half-life
    400``. HC options (Sec. 5.2): ``alpha 0.1, gamma 0.997, lambda 0.9``, no epsilon,
    ``q_init 1.0``. Navigation (Sec. 6.1): ``alpha 0.1, gamma 1.0, lambda 0.9, eps 0.1 ->
    0.01, half-life 100000`` primitive steps.
    """

    alpha: float = 0.1
    """Step size alpha (dimensionless, in (0, 1]). Sec. 5.1, 5.2, 6.1: 0.1."""
    gamma: float = 1.0
    """Discount per primitive step gamma (dimensionless, in [0, 1]). TF, navigation: 1.0;
    HC: 0.997 (Sec. 5.2)."""
    lambda_: float = 0.9
    """Trace decay lambda (dimensionless, in [0, 1]). Sec. 5.1, 5.2, 6.1: 0.9."""
    epsilon0: float = 0.0
    """Initial exploration rate eps_0 (probability). TF: 1.0 (Sec. 5.1); navigation: 0.1."""
    epsilon_inf: float = 0.0
    """Asymptotic exploration rate eps_inf (probability). TF: 0.001; navigation: 0.01."""
    half_life: float = 1.0
    """Clock steps for ``eps - eps_inf`` to halve (select calls, > 0). TF: 400; navigation:
    100000."""
    q_init: float = 0.0
    """Value of a newly seen (state, action) (unit of reward). HC: 1.0, optimistic (Sec. 5.2);
    TF and navigation: 0."""
    trace_threshold: float = 1e-4
    """Traces below this are dropped (dimensionless, >= 0). Not a thesis parameter: the
    sparse-trace cut-off that bounds the cost of a step (spec section 3, issue 4)."""
    replacing: bool = True
    """Replacing traces, ``e(s_t, a_t) = 1`` (eq. 2.7); False: accumulating, ``+= 1``."""

    def __post_init__(self) -> None:
        def bad(name: str, why: str) -> ValueError:
            return ValueError(f"SarsaParams.{name} = {getattr(self, name)!r}: {why}")

        for f in fields(self):
            v = getattr(self, f.name)
            if f.name == "replacing":
                if not isinstance(v, bool | np.bool_):
                    raise bad(f.name, "must be a bool")
                continue
            if isinstance(v, bool) or not isinstance(v, int | float | np.integer | np.floating):
                raise bad(f.name, "must be a number")
            if not math.isfinite(v):
                raise bad(f.name, "must be finite")
        if not 0.0 < self.alpha <= 1.0:
            raise bad("alpha", "must be in (0, 1]")
        for name in ("gamma", "lambda_", "epsilon0", "epsilon_inf"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise bad(name, "must be in [0, 1]")
        if self.half_life <= 0.0:
            raise bad("half_life", "must be > 0")
        if self.trace_threshold < 0.0:
            raise bad("trace_threshold", "must be >= 0")


def smdp_return(rewards: Sequence[float], gamma: float) -> tuple[float, float]:
    """``(rho, gamma**tau)`` for an option that received ``rewards = [r_1, ..., r_tau]``.

    ``rho = sum_{i=0}^{tau-1} gamma^i r_{i+1}`` (eq. 2.9): the first reward is undiscounted
    and the last is discounted by ``gamma^(tau-1)``; the learner then bootstraps with
    ``gamma^tau`` (eq. 2.10). PLASTK (the toolkit the thesis was built with) folded the list
    the other way round, weighting the *last* reward by 1 and the first by ``gamma^(tau-1)``,
    and bootstrapped with ``gamma`` instead of ``gamma^tau`` (spec section 3): both are
    invisible at ``gamma = 1`` and wrong otherwise (HC uses ``gamma = 0.997``).
    ``tests/test_sarsa.py`` pins the right form on a deterministic 3-step option.
    """
    if len(rewards) == 0:
        raise ValueError("an option runs at least one primitive step: rewards is empty")
    g = float(gamma)
    if not 0.0 <= g <= 1.0:
        raise ValueError(f"gamma must be in [0, 1], got {gamma!r}")
    rho, g_i = 0.0, 1.0
    for r in rewards:
        rho += g_i * float(r)
        g_i *= g
    return rho, g_i


@njit(cache=True)
def backup(qf, k, target, terminal, d, alpha, thr, replacing, tk, tu, hm, sc):
    """One backup (eq. 2.5-2.8) of the pair with flat index ``k`` on the flat table ``qf``
    towards ``target``; returns delta = target - Q.

    The live traces are ``tk`` (flat indices) and ``tu`` (e / scale) at positions ``hm[0]
    .. hm[0] + hm[1] - 1``, in order of last visit; the scale is ``sc[0]``; the arrays need
    room for one more trace (``hm[1] < len(tk)``). ``terminal`` or ``d = discount * lambda
    = 0`` clears the traces afterwards; else they decay by ``d`` and those below ``thr``
    are dropped. ``replacing``: ``e(k) = 1`` (moved to the end), else ``e(k) += 1``.
    """
    delta = target - qf[k]
    h = hm[0]
    m = hm[1]
    s = sc[0]
    cap = tk.shape[0]
    found = -1
    for p in range(h + m - 1, h - 1, -1):
        if tk[p] == k:
            found = p
            break
    if found >= 0 and not replacing:
        tu[found] += 1.0 / s
    else:
        if found >= 0:  # replacing: drop k, re-append it at the end
            for p2 in range(found, h + m - 1):
                tk[p2] = tk[p2 + 1]
                tu[p2] = tu[p2 + 1]
            m -= 1
        if h + m == cap:
            for p in range(m):
                tk[p] = tk[h + p]
                tu[p] = tu[h + p]
            h = 0
        tk[h + m] = k
        tu[h + m] = 1.0 / s
        m += 1
    coef = alpha * delta * s
    for p in range(h, h + m):
        qf[tk[p]] += coef * tu[p]
    if terminal or d == 0.0:
        h = 0
        m = 0
        s = 1.0
    else:
        s *= d
        lim = thr / s
        if replacing:  # oldest first is smallest first: drop from the front
            while m > 0 and tu[h] < lim:
                h += 1
                m -= 1
        else:
            kept = 0
            for p in range(h, h + m):
                if tu[p] >= lim:
                    tk[h + kept] = tk[p]
                    tu[h + kept] = tu[p]
                    kept += 1
            m = kept
        if m == 0:
            s = 1.0
            h = 0
        elif s < _MIN_SCALE:
            for p in range(h, h + m):
                tu[p] *= s
            s = 1.0
    hm[0] = h
    hm[1] = m
    sc[0] = s
    return delta


class SarsaLambda:
    """Tabular Sarsa(lambda) over hashed states (see the module docstring for the rules).

    Args:
        n_actions: number of actions (options) available in every state.
        params: ``SarsaParams``.
        seed: seeds the agent's own ``numpy.random.Generator`` (exploration and tie-breaking;
            nothing else is random).

    Attributes:
        n_actions: as given.
        params: as given.
        steps: the epsilon clock, the number of ``select`` calls made with
            ``advance_clock=True``; may be set (e.g. to resume a schedule).
    """

    def __init__(self, n_actions: int, params: SarsaParams | None = None, seed: int = 0) -> None:
        if isinstance(n_actions, bool) or not isinstance(n_actions, int | np.integer):
            raise ValueError(f"n_actions must be a positive integer, got {n_actions!r}")
        if n_actions < 1:
            raise ValueError(f"n_actions must be a positive integer, got {n_actions!r}")
        self.n_actions = int(n_actions)
        self.params = params if params is not None else SarsaParams()
        self.seed = int(seed)
        self.steps = 0
        self._rng = np.random.default_rng(self.seed)
        self._index: dict[Hashable, int] = {}
        self._states: list[Hashable] = []
        self._q = np.empty((_INITIAL_ROWS, self.n_actions), np.float64)
        self._qf = self._q.reshape(-1)  # flat view, refreshed when _q grows
        self._tk = np.zeros(_INITIAL_TRACES, np.int64)  # live traces (``backup``)
        self._tu = np.zeros(_INITIAL_TRACES, np.float64)
        self._hm = np.zeros(2, np.int64)  # first position, count
        self._sc = np.ones(1)  # scale
        # Hot-path copies of the parameters (plumbing: avoids attribute chains per step).
        p = self.params
        self._alpha = float(p.alpha)
        self._gamma = float(p.gamma)
        self._lambda = float(p.lambda_)
        self._thr = float(p.trace_threshold)
        self._replacing = bool(p.replacing)
        self._q_init = float(p.q_init)

    # -- table --------------------------------------------------------------------------

    def _add_row(self, state: Hashable) -> int:
        row = len(self._states)
        if row == self._q.shape[0]:
            grown = np.empty((2 * row, self.n_actions), np.float64)
            grown[:row] = self._q[:row]
            self._q = grown
            self._qf = grown.reshape(-1)
        self._q[row] = self._q_init
        self._index[state] = row
        self._states.append(state)
        return row

    def _row(self, state: Hashable) -> int:
        row = self._index.get(state)
        return self._add_row(state) if row is None else row

    def q(self, state: Hashable) -> np.ndarray:
        """``Q(state, .)``, shape ``(n_actions,)``, a copy; ``q_init`` for an unseen state,
        which this does not add to the table."""
        row = self._index.get(state)
        if row is None:
            return np.full(self.n_actions, self._q_init)
        return self._q[row].copy()

    def set_q(self, state: Hashable, values: Sequence[float]) -> None:
        """Set ``Q(state, .)`` (the row is added if new), e.g. to seed a table from recorded
        experience; the traces and the clock are untouched."""
        v = np.asarray(values, np.float64)
        if v.shape != (self.n_actions,) or not np.all(np.isfinite(v)):
            raise ValueError(f"Q values must be {self.n_actions} finite numbers, got {values!r}")
        row = self._row(state)  # first: adding the row may grow (replace) the table
        self._q[row] = v

    def n_states(self) -> int:
        """Number of visited states (rows of the table)."""
        return len(self._states)

    def states(self) -> list[Hashable]:
        """The visited states, in order of first visit."""
        return list(self._states)

    def table(self) -> dict[Hashable, np.ndarray]:
        """``{state: Q(state, .)}`` for every visited state (copies, in order of first visit)."""
        return {s: self._q[i].copy() for i, s in enumerate(self._states)}

    # -- traces -------------------------------------------------------------------------

    def start_episode(self) -> None:
        """Clear the eligibility traces (the table and the epsilon clock are kept)."""
        self._hm[:] = 0
        self._sc[0] = 1.0

    def n_traces(self) -> int:
        """Number of live (non-zero, above-threshold) eligibility traces."""
        return int(self._hm[1])

    def traces(self) -> dict[tuple[Hashable, int], float]:
        """``{(state, action): e(state, action)}`` for every live trace (for inspection)."""
        n, sc = self.n_actions, float(self._sc[0])
        h, m = self._hm.tolist()
        keys, us = self._tk[h : h + m].tolist(), self._tu[h : h + m].tolist()
        return {(self._states[k // n], k % n): u * sc for k, u in zip(keys, us, strict=True)}

    # -- acting -------------------------------------------------------------------------

    def epsilon(self, t: int | None = None) -> float:
        """``eps(t) = eps_inf + (eps_0 - eps_inf) 2^(-t / half_life)``; ``t`` defaults to the
        current clock ``steps``."""
        p = self.params
        t = self.steps if t is None else t
        return p.epsilon_inf + (p.epsilon0 - p.epsilon_inf) * 2.0 ** (-t / p.half_life)

    def select(self, state: Hashable, *, greedy: bool = False, advance_clock: bool = True) -> int:
        """An epsilon-greedy action in ``state`` (added to the table if new).

        ``greedy=True`` uses epsilon 0. The rate is ``eps(steps)`` read before the clock
        advances, so the first call of a fresh agent explores with ``eps_0``. No random number
        is drawn for the epsilon test when epsilon is 0, nor for a greedy action without ties.
        """
        row = self._index.get(state)
        if row is None:
            row = self._add_row(state)
        eps = 0.0 if greedy else self.epsilon()
        if advance_clock:
            self.steps += 1
        n = self.n_actions
        rng = self._rng
        # int(u * n) with u uniform in [0, 1) is uniform on 0..n-1 and ~10x cheaper than
        # Generator.integers for one scalar; min() guards the impossible n.
        if eps > 0.0 and rng.random() < eps:
            return min(int(rng.random() * n), n - 1)
        if n == 1:
            return 0
        vals = self._q[row].tolist()
        best = max(vals)
        if vals.count(best) == 1:
            return vals.index(best)
        ties = [a for a, v in enumerate(vals) if v == best]
        return ties[min(int(rng.random() * len(ties)), len(ties) - 1)]

    # -- learning -----------------------------------------------------------------------

    def update(
        self,
        s: Hashable,
        a: int,
        reward: float,
        s_next: Hashable,
        a_next: int | None,
        *,
        discount: float | None = None,
    ) -> float:
        """One Sarsa(lambda) backup for ``(s, a) -> reward -> (s_next, a_next)``; returns delta.

        ``a_next=None``: ``s_next`` is terminal, the target is ``reward`` and the traces are
        cleared afterwards (``s_next`` is then not added to the table). ``discount`` defaults
        to ``gamma`` (one primitive step); for an option that ran ``tau`` steps pass
        ``discount = gamma**tau`` and ``reward = rho`` (eq. 2.9-2.10; ``smdp_return``).
        The traces then decay by ``discount * lambda``.
        """
        n = self.n_actions
        if not 0 <= a < n:
            raise ValueError(f"action {a!r} is not in 0..{n - 1}")
        g = self._gamma if discount is None else float(discount)
        if not 0.0 <= g <= 1.0:
            raise ValueError(f"discount must be in [0, 1], got {discount!r}")
        r = float(reward)
        if not math.isfinite(r):
            raise ValueError(f"reward must be finite, got {reward!r}")
        index = self._index
        row = index.get(s)
        if row is None:
            row = self._add_row(s)
        if a_next is None:
            target = r
        else:
            if not 0 <= a_next < n:
                raise ValueError(f"action {a_next!r} is not in 0..{n - 1}")
            row2 = index.get(s_next)
            if row2 is None:
                row2 = self._add_row(s_next)
            target = r + g * self._qf.item(row2 * n + a_next)
        m = int(self._hm[1])
        if m + 1 >= self._tk.shape[0]:  # room for one more trace
            self._grow_traces()
        return backup(
            self._qf,  # after any growth above
            row * n + a,
            target,
            a_next is None,
            g * self._lambda,
            self._alpha,
            self._thr,
            self._replacing,
            self._tk,
            self._tu,
            self._hm,
            self._sc,
        )

    def _grow_traces(self) -> None:
        h, m = self._hm.tolist()
        size = 2 * self._tk.shape[0]
        tk, tu = np.zeros(size, np.int64), np.zeros(size, np.float64)
        tk[:m], tu[:m] = self._tk[h : h + m], self._tu[h : h + m]
        self._tk, self._tu = tk, tu
        self._hm[0] = 0

    # -- persistence (plumbing) ---------------------------------------------------------

    def __repr__(self) -> str:
        return (
            f"SarsaLambda(n_actions={self.n_actions}, n_states={self.n_states()}, "
            f"steps={self.steps}, params={self.params})"
        )

    def save(self, path: str | Path, provenance: dict[str, Any] | None = None) -> Path:
        """Write ``NAME.npz`` (the table ``q``, shape ``(n_states, n_actions)``) and ``NAME.json``
        (parameters, clock, generator state, and the states as JSON, tuples as lists).

        ``path`` is ``NAME``, ``NAME.npz`` or ``NAME.json``. States must be ints, strings or
        (nested) tuples of them; anything else raises ``ValueError`` before a file is
        written. Traces are episode-local and not saved. Returns the npz path.
        """
        meta = {
            "format": FORMAT_NAME,
            "format_version": FORMAT_VERSION,
            "code_version": soda.__version__,
            "params": asdict(self.params),
            "n_actions": self.n_actions,
            "seed": self.seed,
            "steps": int(self.steps),
            "n_states": self.n_states(),
            "states": [_encode_state(s) for s in self._states],
            "rng_state": self._rng.bit_generator.state,
            "provenance": dict(provenance or {}),
        }
        arrays = {"q": self._q[: self.n_states()], "format_version": np.int64(FORMAT_VERSION)}
        return write_pair(path, meta, arrays)

    @classmethod
    def load(cls, path: str | Path) -> SarsaLambda:
        """Read a table written by ``save`` (``NAME``, ``NAME.npz`` or ``NAME.json``).

        Raises ``SarsaFormatError`` (a ``ValueError``) saying what is wrong: a missing file,
        unreadable JSON, another format or version, bad parameters or states, a corrupted
        npz, or a table whose shape or values do not fit the metadata.
        """
        bad = SarsaFormatError
        json_path, npz_path, meta, params, arrays = read_pair(
            path,
            what="a saved Sarsa table",
            error=bad,
            format_name=FORMAT_NAME,
            version=FORMAT_VERSION,
            keys=("n_actions", "seed", "steps", "n_states", "states", "rng_state"),
            params_type=SarsaParams,
            arrays=("q",),
        )
        for key in ("n_actions", "seed", "steps", "n_states"):
            v = meta[key]
            if (
                not isinstance(v, int)
                or isinstance(v, bool)
                or v < (1 if key == "n_actions" else 0)
            ):
                raise bad(f"{json_path}: {key} must be a non-negative integer, got {v!r}")
        raw_states = meta["states"]
        if not isinstance(raw_states, list) or len(raw_states) != meta["n_states"]:
            raise bad(f"{json_path}: states must be a list of n_states = {meta['n_states']} items")
        try:
            states = [_decode_state(s) for s in raw_states]
        except ValueError as exc:
            raise bad(f"{json_path}: {exc}") from None
        if len(set(states)) != len(states):
            raise bad(f"{json_path}: states has duplicates")

        q = arrays["q"]
        shape = (meta["n_states"], meta["n_actions"])
        if q.shape != shape or q.dtype.kind not in "fi":
            raise bad(
                f"{npz_path}: q has shape {q.shape} and dtype {q.dtype}, expected float {shape} "
                f"(n_states, n_actions) from {json_path.name}"
            )
        if not np.isfinite(q).all():
            raise bad(f"{npz_path}: q has non-finite values")

        agent = cls(meta["n_actions"], params, seed=meta["seed"])
        try:
            agent._rng.bit_generator.state = meta["rng_state"]
        except (TypeError, ValueError, KeyError) as exc:
            raise bad(f"{json_path}: bad rng_state: {exc}") from None
        agent.steps = meta["steps"]
        for s in states:
            agent._add_row(s)
        agent._q[: len(states)] = q
        return agent


def _encode_state(state: Any) -> Any:
    """A state as JSON: ints and strings as themselves, tuples as lists (recursively)."""
    if isinstance(state, tuple):
        return [_encode_state(x) for x in state]
    if isinstance(state, str):
        return state
    if isinstance(state, int | np.integer) and not isinstance(state, bool | np.bool_):
        return int(state)
    raise ValueError(
        f"cannot save state {state!r} ({type(state).__name__}): states must be ints, strings "
        "or tuples of them"
    )


def _decode_state(obj: Any) -> Hashable:
    if isinstance(obj, list):
        return tuple(_decode_state(x) for x in obj)
    if isinstance(obj, str) or (isinstance(obj, int) and not isinstance(obj, bool)):
        return obj
    raise ValueError(f"bad state entry {obj!r}: expected an int, a string or a list")
