"""The navigation agent's compiled episodes (plumbing for speed): A0, and the options
conditions TF and A1.

Each runs one whole learning episode of a ``NavigationAgent`` in one compiled call, bit for
bit the episode its readable Python specification runs (``tests/test_nav_kernels.py`` and
``tests/test_option_speed.py`` pin them together):

- ``_a0_episode``: the A0 agent (specification ``navigation.a0_episode_steps``): per
  primitive step the simulator, the winner, the compass, a Sarsa(lambda) backup on a dense
  table over all state codes and the next epsilon-greedy decision.
- ``_options_episode``: the A1 and TF agents (specification: the options' steppers driven by
  ``NavigationAgent._options_episode_steps``): per decision the epsilon-greedy choice of
  the navigation learner, then TF_ij (``trajectory_following.TrajectoryFollowing.steps``)
  and, for A1, HC_k (``hill_climbing.HillClimbing.steps``), each learning with its own
  Sarsa(lambda) as it runs, the goal test and the step budget after every primitive step
  (``navigation.GoalWatch``, ``cut_off``), and the SMDP backup of the decision (eq.
  2.9-2.10). The oracle A1's sampling climber stays a Python stepper.

How "bit for bit" is kept: the same float operations in the same order (``sarsa.backup`` is
the one backup of every learner; ``options.observe`` the one percept; ``step_batch`` the one
simulator step), and every learner draws from its own ``numpy`` Generator, handed to the
kernel (numba shares the Generator's state with the Python object), in the same order.

``CompiledOptions`` holds the option learners in the kernel's form: for each collection
(TF_ij: slot ``i * n_units + row(j)``, 3 actions; HC_k: slot ``row(k)``, 4 actions) one Q
table whose rows are ``(slot, Top-n state)`` pairs in order of first visit, found through a
typed dict from ``slot * n_units**n + code(Top-n rows)``; each slot's epsilon clock, runs
and Generator. It converts exactly to and from the ``SarsaLambda`` of every option object
(``to_python``, ``from_python``), lazily, as ``navigation._DenseTable`` does for the
navigation table. The eligibility traces are one buffer per collection: every option run
starts by clearing its traces (``SarsaLambda.start_episode``), so only the running option's
are ever live (they are not saved either).

Why the per-step helpers (``_a0_step``, ``_watch``, ``_step_world``, ``_option_row``,
``_select``, ``_epsilon``, ``_use``) are ``inline="always"``: numba passes a tuple argument
to a compiled call member by member, every array as its several fields, and counts the
references of the arrays it unpacks; an agent's tuples hold dozens of arrays, and these are
called every primitive step. Inlined, those copies go. With the simulator's own inlining
(docs/benchmarks.md, "Inlined calls"), an A0 step at 30 units went 7.2-7.4 -> 5.9-6.0 us
and a TF step at 91 units 8.3-8.4 -> 7.2-7.6 us. The option runs (``_tf_run``, ``_hc_run``)
are inlined into the episode, their one caller, for the same reason: a TF step 15-18 %
cheaper in ``soda bench agent`` (its kernels loaded from the cache; 2 % when compiled in
the measuring process, docs/benchmarks.md, "The bench agent's two halves"). Inlining the percept
(``observe``) or the state code bought nothing measurable and is not done.

Inlining moves the counting, it does not remove it: an inlined call copies its array
arguments, and those copies are counted too. What removes it is ``sim.borrowed``: the
Python-facing entries (``_a0_episode_parts``, ``_options_episode_parts``, and
``batch._a0_lockstep`` per round) hand the kernels uncounted views of all their arrays, so
the counts, atomic operations that were 18 % of a TF agent's time at 91 units, become calls
that return at once (docs/benchmarks.md, "Uncounted array views"). Those calls still cost:
every array taken out of a tuple is counted where it is taken, so the option runs
(``_tf_run``, ``_hc_run``) take the world's and the store's arrays out once per run, not
once per step in their loops (TF: 10.0 -> 7.5 % of a profile's samples in ``_tf_run``).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, types
from numba.typed import Dict as NumbaDict
from numba.typed import List as NumbaList

from soda.learn.features import winner_near
from soda.learn.high_level import HighLevelActions
from soda.learn.hill_climbing import HCOptions
from soda.learn.options import learner_seed, observe
from soda.learn.sarsa import SarsaParams, backup
from soda.learn.trajectory_following import TFOptions, tf_actions
from soda.sim.borrowed import borrowed, flat
from soda.sim.motor import MotorBasis
from soda.sim.world import step_batch

N_COMPASS = 8
"""Sectors of the eight-point compass (``soda.sim.sensors.compass``)."""


@njit(cache=True)
def _state_code(poses, stall, ranges, units, ids, coding):
    """Dense code of the state tuple and the winner's row.

    ``code = (((stall * 8 + compass) * nbx + bx) * nby + by) * n_units + winner_row``;
    ``units = (W, D, seg, sy, last)``: the weights, their distances (``FeatureMap.
    unit_distances``), their segment sums (``FeatureMap.unit_segments``), a buffer for the
    scan's and a (1,) array holding the last winner's row, ``winner_near``'s guess (updated);
    the winner is ``features.winner_index``'s, bit for bit.
    """
    W, D, seg, sy, last = units
    wrow = winner_near(W, ids, D, seg, ranges[0], last[0], sy)
    last[0] = wrow
    return _code_of(poses, stall, wrow, W.shape[0], coding), wrow


@njit(cache=True)
def _code_of(poses, stall, wrow, n_units, coding):
    """``_state_code``'s code for a known winner row."""
    xmin, ymin, bin_m, nbx, nby = coding
    th = poses[0, 2]
    c = int(math.floor((th + math.pi / 8) / (math.pi / 4))) % N_COMPASS
    bx = 0
    by = 0
    if bin_m > 0.0:
        bx = min(max(int(math.floor((poses[0, 0] - xmin) / bin_m)), 0), nbx - 1)
        by = min(max(int(math.floor((poses[0, 1] - ymin) / bin_m)), 0), nby - 1)
    st = 1 if stall[0] else 0
    return (((st * N_COMPASS + c) * nbx + bx) * nby + by) * n_units + wrow


@njit(cache=True, inline="always")
def _select(q, row, rng, eps):
    """``SarsaLambda.select`` on row ``row`` of a dense table: the same draws, same ties."""
    n = q.shape[1]
    if eps > 0.0 and rng.random() < eps:
        return min(int(rng.random() * n), n - 1)
    if n == 1:
        return 0
    best = q[row, 0]
    for a in range(1, n):
        if q[row, a] > best:
            best = q[row, a]
    ties = 0
    first = -1
    for a in range(n):
        if q[row, a] == best:
            if first < 0:
                first = a
            ties += 1
    if ties == 1:
        return first
    j = min(int(rng.random() * ties), ties - 1)
    for a in range(n):
        if q[row, a] == best:
            if j == 0:
                return a
            j -= 1
    return first


@njit(cache=True)
def _mark(seen, order, n_order, code):
    if not seen[code]:
        seen[code] = True
        order[n_order[0]] = code
        n_order[0] += 1


@njit(cache=True, inline="always")
def _step_world(wd, vel):
    """``step_batch`` with commands ``vel`` (1, 2) on the world's arrays ``wd = (poses,
    steps, robot_ids, seed, motor_noise, laser_noise, robot, laser, cells, res, gx0, gy0,
    geo, ranges, stall)`` (``NavigationAgent._world_args``)."""
    poses, steps, robot_ids, seed, motor_noise, laser_noise, robot, laser = wd[:8]
    cells, res, gx0, gy0, geo, ranges, stall = wd[8:]
    step_batch(
        poses,
        steps,
        robot_ids,
        seed,
        vel,
        motor_noise,
        laser_noise,
        robot,
        laser,
        cells,
        res,
        gx0,
        gy0,
        geo,
        ranges,
        stall,
    )


@njit(cache=True)
def _a0_first(ag):
    """The first decision of an A0 episode from the world's current (reset) state.

    ``ag = (world, vel, task, nav, rec_poses, rec_winners, rec_actions)`` is one agent's
    kernel arguments (``NavigationAgent._a0_args``): ``world`` the world's arrays
    (``_step_world``), ``vel`` (4, 1, 2) the commands of A0, ``task = (goal x, goal y,
    radius, max_steps, r_goal, r_step, r_stall)``, ``nav = (units, ids, coding, q, seen,
    order, n_order, rng, clock, learn, tk, tu, hm, sc, trans)`` the navigation learner:
    ``units`` as ``_state_code``'s, ``learn = (alpha, gamma, lambda, eps0, eps_inf,
    half_life, threshold)``, ``clock`` (1,) the epsilon clock, ``trans`` counts ``(code * 4
    + a) * n_codes + code'``; the recorders are filled when non-empty. Returns (code,
    action).
    """
    wd, _, _, nav, rec_poses, rec_winners, rec_actions = ag
    poses, ranges, stall = wd[0], wd[13], wd[14]
    units, ids, coding, q, seen, order, n_order, rng, clock, learn = nav[:10]
    _, _, _, eps0, eps_inf, half_life, _ = learn
    code, wrow = _state_code(poses, stall, ranges, units, ids, coding)
    _mark(seen, order, n_order, code)
    eps = eps_inf + (eps0 - eps_inf) * 2.0 ** (-clock[0] / half_life)
    clock[0] += 1
    a = _select(q, code, rng, eps)
    if rec_poses.shape[0] > 0:
        for j in range(3):
            rec_poses[0, j] = poses[0, j]
        rec_winners[0] = ids[wrow]
        rec_actions[0] = a
    return code, a


@njit(cache=True, inline="always")
def _a0_step(ag, t, code, a):
    """Primitive step ``t`` (1-based) of an A0 episode: act ``a`` in state ``code``, learn,
    decide. Returns (next code, next action, reward, stalled, episode over, goal reached)."""
    wd, vel, task, nav, rec_poses, rec_winners, rec_actions = ag
    poses, ranges, stall = wd[0], wd[13], wd[14]
    units, ids, coding, q, seen, order, n_order, rng, clock, learn = nav[:10]
    tk, tu, hm, sc, trans = nav[10:]
    gx, gy, radius, max_steps_f, r_goal, r_step, r_stall = task
    alpha, gamma, lam, eps0, eps_inf, half_life, thr = learn
    n_a = q.shape[1]
    n_codes = q.shape[0]
    qf = flat(q)
    _step_world(wd, vel[a])
    reached = math.hypot(poses[0, 0] - gx, poses[0, 1] - gy) <= radius
    st = stall[0]
    r = r_goal if reached else (r_stall if st else r_step)
    code2, wrow2 = _state_code(poses, stall, ranges, units, ids, coding)
    key = (code * n_a + a) * n_codes + code2
    trans[key] = trans.get(key, 0) + 1
    if rec_poses.shape[0] > 0:
        for j in range(3):
            rec_poses[t, j] = poses[0, j]
    k = code * n_a + a
    if reached:
        backup(qf, k, r, True, 0.0, alpha, thr, True, tk, tu, hm, sc)
        return code2, a, r, st, True, True
    _mark(seen, order, n_order, code2)
    if t == int(max_steps_f):  # truncation: bootstrap from the greedy action, clock untouched
        a2 = _select(q, code2, rng, 0.0)
        backup(
            qf, k, r + gamma * q[code2, a2], False, gamma * lam, alpha, thr, True, tk, tu, hm, sc
        )
        return code2, a2, r, st, True, False
    eps = eps_inf + (eps0 - eps_inf) * 2.0 ** (-clock[0] / half_life)
    clock[0] += 1
    a2 = _select(q, code2, rng, eps)
    backup(qf, k, r + gamma * q[code2, a2], False, gamma * lam, alpha, thr, True, tk, tu, hm, sc)
    if rec_poses.shape[0] > 0:
        rec_winners[t] = ids[wrow2]
        rec_actions[t] = a2
    return code2, a2, r, st, False, False


@njit(cache=True)
def _a0_episode(ag):
    """One A0 episode (``_a0_first``, then ``_a0_step`` until the goal or the time-out);
    see ``a0_episode_reference``. Returns (steps, reward, success, stalls)."""
    code, a = _a0_first(ag)
    total = 0.0
    n_stalls = 0
    t = 0
    while True:
        t += 1
        code, a, r, st, done, success = _a0_step(ag, t, code, a)
        total += r
        n_stalls += st
        if done:
            return t, total, success, n_stalls


# --------------------------------------------------------------------------------------------
# The compiled options episode (TF, A1)
# --------------------------------------------------------------------------------------------

# Per-episode scalars of the goal watch and of the action in progress, ``_options_episode``'s
# ``wv`` array: primitive steps, stalls, goal reached, then the action's SMDP return rho,
# its discount gamma^tau and the plain sum of its rewards (``GoalWatch.rewards``), and the
# episode's reward (the sum of those sums, as ``_options_episode_steps`` adds them).
_W_STEPS, _W_STALLS, _W_REACHED, _W_RHO, _W_DISCOUNT, _W_SUM, _W_TOTAL = range(7)
WATCH_SIZE = 7


@njit(cache=True, inline="always")
def _watch(poses, stall, task, gamma, wv, trail):
    """``GoalWatch.step`` after a simulator step (``poses``, ``stall`` the world's): its
    reward into the action's sums, the trail. Returns (stalled, cut: goal reached or budget
    spent)."""
    gx, gy, radius, budget, r_goal, r_step, r_stall = task
    n = wv[_W_STEPS] + 1.0
    wv[_W_STEPS] = n
    reached = math.hypot(poses[0, 0] - gx, poses[0, 1] - gy) <= radius
    st = stall[0]
    if st:
        wv[_W_STALLS] += 1.0
        r = r_goal if reached else r_stall
    else:
        r = r_goal if reached else r_step
    wv[_W_RHO] += wv[_W_DISCOUNT] * r  # smdp_return's fold, step by step
    wv[_W_DISCOUNT] *= gamma
    wv[_W_SUM] += r
    if trail.shape[0] > 0:
        k = int(n)
        for c in range(3):
            trail[k, c] = poses[0, c]
    if reached:
        wv[_W_REACHED] = 1.0
    return st, reached or n >= budget


@njit(cache=True, inline="always")
def _use(used, n_used, runs, slot):
    """Mark ``slot`` as run (its option object exists from its first run on, in this order):
    ``runs[slot] < 0`` until then (-1 - runs)."""
    if runs[slot] < 0:
        runs[slot] = -1 - runs[slot]
        used[n_used[0]] = slot
        n_used[0] += 1


@njit(cache=True, inline="always")
def _option_row(q, row_slot, row_code, n_rows, index, slot, rows, n, n_units, q_init, hint):
    """The Q row of option ``slot``'s Top-n state ``rows[:n]`` (feature rows), added with
    ``q_init`` if new (``SarsaLambda._row``); the first five arguments are the option
    store's (``CompiledOptions.store``). ``hint``: a row to try first (the last step's; -1
    for none): consecutive scans mostly share their Top-n, and a row is one (slot, code)
    pair, so a match is the answer without the dict's two lookups."""
    code = 0
    for k in range(n):
        code = code * n_units + rows[k]
    if hint >= 0 and row_code[hint] == code and row_slot[hint] == slot:
        return hint
    span = 1
    for _ in range(n):
        span *= n_units
    key = slot * span + code
    if key in index:  # (``index.get`` is typed Optional, which cannot index the table)
        return index[key]
    r = n_rows[0]
    if r == q.shape[0]:
        raise RuntimeError("CompiledOptions: the option table is full (reserve failed)")
    n_rows[0] = r + 1
    index[key] = r
    row_slot[r] = slot
    row_code[r] = code
    for a in range(q.shape[1]):
        q[r, a] = q_init
    return r


@njit(cache=True, inline="always")
def _epsilon(eps0, eps_inf, half_life, t):
    """``SarsaLambda.epsilon(t)``."""
    return eps_inf + (eps0 - eps_inf) * 2.0 ** (-t / half_life)


@njit(cache=True)
def _winner(per, ranges):
    """The row of the current scan's winner, Top-1 of ``observe`` (``Percept.winner``: the
    options agents' ``state`` reads it so; the memo answers a scan already seen)."""
    W, ids, near, inv_s2, top, memo_y, memo_rows, memo = per
    observe(W, ids, near, ranges[0], 0, inv_s2, top[:1], memo_y, memo_rows, memo)
    return memo_rows[0]


@njit(cache=True, inline="always")
def _tf_run(i, jrow, wd, vel_i, task, gamma_nav, wv, trail, per, store, prm):
    """TF_ij from the current scan (``TrajectoryFollowing.steps`` with ``learn=True``).

    Returns (status, steps): status 0 ended by itself (terminated or timed out), 1 cut off
    by the goal watch after its last step (no backup for it), 2 not initiated (0 steps).
    """
    W, ids, near, inv_s2, top, memo_y, memo_rows, memo = per
    q, row_slot, row_code, n_rows, index, clocks, runs, used, n_used, tk, tu, hm, sc, gens = store
    alpha, gamma, lam, eps0, eps_inf, half_life, thr, replacing, q_init = prm[:9]
    max_steps, stall_limit, n = prm[9:]
    n_units = W.shape[0]
    n_a = q.shape[1]
    qf = flat(q)
    poses, steps, robot_ids, seed, motor_noise, laser_noise, robot, laser = wd[:8]
    cells, res, gx0, gy0, geo, ranges, stall = wd[8:]  # once: in the loop, counted per step
    y = ranges[0]  # the scan, rewritten in place by every step; one view for the run
    tn = top[:n]
    slot = i * n_units + jrow
    _use(used, n_used, runs, slot)
    observe(W, ids, near, y, jrow, inv_s2, tn, memo_y, memo_rows, memo)
    if memo_rows[0] != jrow:
        return 2, 0
    row = _option_row(q, row_slot, row_code, n_rows, index, slot, memo_rows, n, n_units, q_init, -1)
    rng = gens[slot]
    hm[0] = 0  # start_episode
    hm[1] = 0
    sc[0] = 1.0
    eps = _epsilon(eps0, eps_inf, half_life, clocks[slot])
    clocks[slot] += 1
    a = _select(q, row, rng, eps)
    run_of_stalls = 0
    d = gamma * lam
    t = 0
    while t < max_steps:
        t += 1
        step_batch(  # not _step_world: it would take the arrays out of wd every step
            poses,
            steps,
            robot_ids,
            seed,
            vel_i[a],
            motor_noise,
            laser_noise,
            robot,
            laser,
            cells,
            res,
            gx0,
            gy0,
            geo,
            ranges,
            stall,
        )
        st, cut = _watch(poses, stall, task, gamma_nav, wv, trail)
        if cut:
            return 1, t
        f = observe(W, ids, near, y, jrow, inv_s2, tn, memo_y, memo_rows, memo)
        run_of_stalls = run_of_stalls + 1 if st else 0
        k = row * n_a + a
        if memo_rows[0] != jrow or (stall_limit > 0 and run_of_stalls >= stall_limit):
            backup(qf, k, 0.0, True, d, alpha, thr, replacing, tk, tu, hm, sc)  # eq. 3.6
            break
        row2 = _option_row(
            q, row_slot, row_code, n_rows, index, slot, memo_rows, n, n_units, q_init, row
        )
        if t == max_steps:  # truncation: bootstrap from the greedy action
            a2 = _select(q, row2, rng, 0.0)
            backup(qf, k, f + gamma * q[row2, a2], False, d, alpha, thr, replacing, tk, tu, hm, sc)
            break
        eps = _epsilon(eps0, eps_inf, half_life, clocks[slot])
        clocks[slot] += 1
        a2 = _select(q, row2, rng, eps)
        backup(qf, k, f + gamma * q[row2, a2], False, d, alpha, thr, replacing, tk, tu, hm, sc)
        row = row2
        a = a2
    runs[slot] += 1
    return 0, t


@njit(cache=True, inline="always")
def _hc_run(wd, vel, task, gamma_nav, wv, trail, per, store, prm, window):
    """HC_k, k the winner of the current scan (``HillClimbing.steps`` with ``learn=True``);
    ``window`` (c_w,) is the k-Markov test's buffer. Returns (status, steps) as ``_tf_run``.
    """
    W, ids, near, inv_s2, top, memo_y, memo_rows, memo = per
    q, row_slot, row_code, n_rows, index, clocks, runs, used, n_used, tk, tu, hm, sc, gens = store
    alpha, gamma, lam, _, _, _, thr, replacing, q_init = prm[:9]
    max_steps, n, c_w, c_stop, c_r1, c_r2, signed, end_on_exit, stall_ok = prm[9:]
    n_units = W.shape[0]
    n_a = q.shape[1]
    qf = flat(q)
    poses, steps, robot_ids, seed, motor_noise, laser_noise, robot, laser = wd[:8]
    cells, res, gx0, gy0, geo, ranges, stall = wd[8:]  # once: in the loop, counted per step
    krow = _winner(per, ranges)
    y = ranges[0]  # the scan, rewritten in place by every step; one view for the run
    tn = top[:n]
    slot = krow
    _use(used, n_used, runs, slot)
    f = observe(W, ids, near, y, krow, inv_s2, tn, memo_y, memo_rows, memo)
    row = _option_row(q, row_slot, row_code, n_rows, index, slot, memo_rows, n, n_units, q_init, -1)
    rng = gens[slot]
    hm[0] = 0  # start_episode
    hm[1] = 0
    sc[0] = 1.0
    clocks[slot] += 1  # greedy: optimism explores, the clock still counts
    a = _select(q, row, rng, 0.0)
    d = gamma * lam
    count = 0
    head = 0
    t = 0
    while t < max_steps:
        t += 1
        step_batch(  # not _step_world: it would take the arrays out of wd every step
            poses,
            steps,
            robot_ids,
            seed,
            vel[a],
            motor_noise,
            laser_noise,
            robot,
            laser,
            cells,
            res,
            gx0,
            gy0,
            geo,
            ranges,
            stall,
        )
        st, cut = _watch(poses, stall, task, gamma_nav, wv, trail)
        if cut:
            return 1, t
        f2 = observe(W, ids, near, y, krow, inv_s2, tn, memo_y, memo_rows, memo)
        delta = f2 - f
        f = f2
        v = delta if signed else abs(delta)
        if count < c_w:  # the deque of the last c_w deltas, oldest at ``head``
            window[count] = v
            count += 1
        else:
            window[head] = v
            head = head + 1 if head + 1 < c_w else 0
        stop = False
        if (stall_ok or not st) and count >= c_w:  # hill_climbing.k_markov_stop
            total = 0.0  # oldest to newest, as the deque sums: from head to the end, then 0..
            for p in range(head, c_w):
                total += window[p]
            for p in range(head):
                total += window[p]
            stop = total / c_w < c_stop
        k = row * n_a + a
        if stop or (end_on_exit and memo_rows[0] != krow):
            backup(qf, k, f2, True, d, alpha, thr, replacing, tk, tu, hm, sc)  # eq. 3.15
            break
        r = c_r1 * delta - c_r2
        row2 = _option_row(
            q, row_slot, row_code, n_rows, index, slot, memo_rows, n, n_units, q_init, row
        )
        clocks[slot] += 1
        a2 = _select(q, row2, rng, 0.0)
        backup(qf, k, r + gamma * q[row2, a2], False, d, alpha, thr, replacing, tk, tu, hm, sc)
        row = row2
        a = a2
    runs[slot] += 1
    return 0, t


@njit(cache=True)
def _options_episode(nav, wd, task, per, tf, hc, use_hc, window, wv, trail, log, stats):
    """One learning episode of an A1 (``use_hc``) or TF agent from the world's current
    (reset) state; see the module docstring. Returns the number of decisions.

    ``nav = (units, ids, coding, q, seen, order, n_order, rng, clock, learn, tk, tu, hm, sc,
    trans)`` is the navigation learner as in the A0 kernel (``_a0_first``); ``tf`` and ``hc``
    are ``(store, params, velocities)`` of the collections (``CompiledOptions.args``);
    ``wv`` (6,) the watch (``_W_*``, zeroed); ``trail`` (T + 1, 3) the poses when recording
    (else empty); ``log`` (T, 4) int64 the decisions' start step, winner id, action and HC
    start step (-1: none), when recording; ``stats`` (T, 11) float64 per decision: start
    winner id, action, compass, end winner id, end x, end y, TF end x, TF end y, HC unit id,
    HC's last winner id (-1 for TF-only), 1 if the action finished (0: cut off).
    """
    _, ids, coding, qn, seen, order, n_order, rng, clock, learn = nav[:10]
    tkn, tun, hmn, scn, trans = nav[10:]
    alpha, gamma, lam, eps0, eps_inf, half_life, thr = learn
    poses, stall, ranges = wd[0], wd[14], wd[13]
    W = per[0]
    budget = task[3]
    tf_store, tf_prm, tf_vel = tf
    hc_store, hc_prm, hc_vel = hc
    n_a = qn.shape[1]
    n_codes = qn.shape[0]
    qfn = flat(qn)
    recording = trail.shape[0] > 0
    if recording:
        for c in range(3):
            trail[0, c] = poses[0, c]
    n_units = W.shape[0]
    wrow = _winner(per, ranges)
    code = _code_of(poses, stall, wrow, n_units, coding)
    _mark(seen, order, n_order, code)
    a = _select(qn, code, rng, _epsilon(eps0, eps_inf, half_life, clock[0]))
    n_dec = 0
    while True:
        start = wv[_W_STEPS]
        wv[_W_RHO] = 0.0
        wv[_W_DISCOUNT] = 1.0
        wv[_W_SUM] = 0.0
        compass = (code // (n_units * coding[3] * coding[4])) % N_COMPASS
        # TF_ij with j the winner now (the state's), then HC on the winner where TF ended
        status, t_tf = _tf_run(
            a, wrow, wd, tf_vel[a], task, gamma, wv, trail, per, tf_store, tf_prm
        )
        tf_x = poses[0, 0]
        tf_y = poses[0, 1]
        hc_start = -1
        hc_unit = -1
        if status != 1 and use_hc:
            hc_start = t_tf
            hc_unit = ids[_winner(per, ranges)]
            status, _ = _hc_run(wd, hc_vel, task, gamma, wv, trail, per, hc_store, hc_prm, window)
        wrow2 = _winner(per, ranges)
        code2 = _code_of(poses, stall, wrow2, n_units, coding)
        row = stats[n_dec]
        row[0] = ids[wrow]
        row[1] = a
        row[2] = compass
        row[3] = ids[wrow2]
        row[4] = poses[0, 0]
        row[5] = poses[0, 1]
        row[6] = tf_x
        row[7] = tf_y
        row[8] = hc_unit
        row[9] = ids[wrow2] if use_hc else -1
        row[10] = 1.0 if status != 1 else 0.0
        if recording:
            log[n_dec, 0] = int(start)
            log[n_dec, 1] = ids[wrow]
            log[n_dec, 2] = a
            log[n_dec, 3] = -1 if hc_start < 0 else int(start) + hc_start
        n_dec += 1
        if wv[_W_STEPS] == start:
            raise RuntimeError("an A1/TF action took no primitive step")
        wv[_W_TOTAL] += wv[_W_SUM]
        rho = wv[_W_RHO]
        discount = wv[_W_DISCOUNT]
        clock[0] += int(wv[_W_STEPS] - start)
        key = (code * n_a + a) * n_codes + code2
        trans[key] = trans.get(key, 0) + 1
        k = code * n_a + a
        if wv[_W_REACHED] > 0.0:
            backup(qfn, k, rho, True, gamma * lam, alpha, thr, True, tkn, tun, hmn, scn)
            return n_dec
        _mark(seen, order, n_order, code2)
        if wv[_W_STEPS] >= budget:  # time-out: a truncation
            a2 = _select(qn, code2, rng, 0.0)
        else:
            a2 = _select(qn, code2, rng, _epsilon(eps0, eps_inf, half_life, clock[0]))
        target = rho + discount * qn[code2, a2]
        backup(qfn, k, target, False, discount * lam, alpha, thr, True, tkn, tun, hmn, scn)
        if wv[_W_STEPS] >= budget:
            return n_dec
        code = code2
        wrow = wrow2
        a = a2


# --------------------------------------------------------------------------------------------
# Calls from Python (plumbing)
# --------------------------------------------------------------------------------------------
# numba types every argument of a call from Python. A tuple of arrays and numbers is typed in
# C, from a fingerprint it has seen before; a tuple that holds a Generator, a typed Dict or a
# typed List is typed in Python instead, element by element: 0.5 ms for the navigation
# learner's tuple, 1.1 ms for an options episode's arguments, on every episode (measured).
# So ``a0_episode`` and ``options_episode`` pass those few objects as arguments of their own,
# and the kernels below put the tuples back together.


def _split_nav(nav: tuple) -> tuple:
    """``nav`` (``_a0_first``) without its Generator (7) and transition counts (14)."""
    return nav[:7] + nav[8:14], nav[7], nav[14]


def _split_store(store: tuple) -> tuple:
    """An option store (``CompiledOptions.store``) without its typed Dict (4) and its List
    of Generators (13)."""
    return store[:4] + store[5:13], store[4], store[13]


@njit(cache=True)
def _join_nav(nav0, rng, trans):
    return (*nav0[:7], rng, *nav0[7:], trans)


@njit(cache=True)
def _join_store(s0, index, gens):
    return (*s0[:4], index, *s0[4:], gens)


@njit(cache=True)
def _a0_episode_parts(ag0, rng, trans):
    world, vel, task, nav0, rec_poses, rec_winners, rec_actions = ag0
    nav = _join_nav(nav0, rng, trans)
    return _a0_episode(borrowed((world, vel, task, nav, rec_poses, rec_winners, rec_actions)))


def a0_episode(ag: tuple) -> tuple:
    """``_a0_episode(ag)``, called from Python without typing its Generator and Dict there."""
    nav0, rng, trans = _split_nav(ag[3])
    return _a0_episode_parts((*ag[:3], nav0, *ag[4:]), rng, trans)


@njit(cache=True)
def _options_episode_parts(nav0, rng, trans, tf0, tfd, tfg, hc0, hcd, hcg, rest):
    nav = borrowed(_join_nav(nav0, rng, trans))
    tf = borrowed((_join_store(tf0[0], tfd, tfg), *tf0[1:]))
    hc = borrowed((_join_store(hc0[0], hcd, hcg), *hc0[1:]))
    wd, task, per, use_hc, window, wv, trail, log, stats = borrowed(rest)
    return _options_episode(nav, wd, task, per, tf, hc, use_hc, window, wv, trail, log, stats)


def options_episode(nav, wd, task, per, tf, hc, use_hc, window, wv, trail, log, stats) -> int:
    """``_options_episode`` (same arguments), called from Python without typing its
    Generators, Dicts and Lists there."""
    nav0, rng, trans = _split_nav(nav)
    tf0, tfd, tfg = _split_store(tf[0])
    hc0, hcd, hcg = _split_store(hc[0])
    rest = (wd, task, per, use_hc, window, wv, trail, log, stats)
    return _options_episode_parts(
        nav0, rng, trans, (tf0, *tf[1:]), tfd, tfg, (hc0, *hc[1:]), hcd, hcg, rest
    )


# --------------------------------------------------------------------------------------------
# The option learners in the kernel's form
# --------------------------------------------------------------------------------------------


@njit(cache=True)
def _fill_rows(store, slot, codes, qs, span):
    """Append the rows ``codes`` (Top-n codes) with values ``qs`` to option ``slot``."""
    q, row_slot, row_code, n_rows, index = store[:5]
    for p in range(codes.shape[0]):
        r = n_rows[0]
        n_rows[0] = r + 1
        index[slot * span + codes[p]] = r
        row_slot[r] = slot
        row_code[r] = codes[p]
        q[r, :] = qs[p]


class CompiledOptions:
    """One option collection (``TFOptions`` or ``HCOptions``) in the kernel's form (module
    docstring); ``to_python`` and ``from_python`` convert exactly.

    Args:
        options: the collection whose option objects this mirrors.
        n_directions: 4 for TF_ij (one slot per direction i and unit), 1 for HC_k.
        n_actions: actions of each option (TF: 3, eq. 3.7; HC: 4).
        top_n: n of the options' Top-n state.
        max_steps: the options' safety cap (bounds the live traces of one run).
        ids: the feature map's unit ids, by row.

    Attributes:
        dirty: the kernel's tables are newer than the option objects'.
        stale: the option objects are newer (or may have been changed by their holder).
    """

    def __init__(
        self,
        options: TFOptions | HCOptions,
        n_directions: int,
        n_actions: int,
        top_n: int,
        max_steps: int,
        ids: np.ndarray,
    ) -> None:
        self.options = options
        self.ids = ids
        self.n_units = int(ids.shape[0])
        self.top_n = int(top_n)
        self.span = self.n_units**self.top_n
        if self.n_units * n_directions * self.span >= 2**62:
            raise ValueError("the Top-n states of this feature map do not fit a 64-bit code")
        self.n_directions = int(n_directions)
        self._row_of = {int(u): k for k, u in enumerate(ids.tolist())}
        n_slots = n_directions * self.n_units
        cap = 4096
        self.q = np.empty((cap, n_actions))
        self.row_slot = np.empty(cap, np.int64)
        self.row_code = np.empty(cap, np.int64)
        self.n_rows = np.zeros(1, np.int64)
        self.index = NumbaDict.empty(key_type=types.int64, value_type=types.int64)
        self.clocks = np.zeros(n_slots, np.int64)
        self.runs = np.full(n_slots, -1, np.int64)  # -1: never run (``_use``)
        self.used = np.zeros(n_slots, np.int64)
        self.n_used = np.zeros(1, np.int64)
        self.tk = np.zeros(max_steps + 2, np.int64)
        self.tu = np.zeros(max_steps + 2)
        self.hm = np.zeros(2, np.int64)
        self.sc = np.ones(1)
        # Every slot's Generator as the option object it would create would seed it
        # (``TFOptions.option``, ``HCOptions.option``), so an option first run inside the
        # kernel draws what it would have drawn.
        self._gens = [
            np.random.default_rng(learner_seed(options.seed, *self.key(s))) for s in range(n_slots)
        ]
        self.gens = NumbaList(self._gens)
        self.dirty = False
        self.stale = True

    def key(self, slot: int) -> tuple[int, ...]:
        """The arguments of the collection's ``option`` for a slot: (i, j) for TF_ij, (k,)
        for HC_k."""
        i, row = divmod(int(slot), self.n_units)
        unit = int(self.ids[row])
        return (i, unit) if self.n_directions > 1 else (unit,)

    def slot(self, key: tuple[int, int] | int) -> int:
        """The slot of an option's key in its collection: (i, j) for TF_ij, k for HC_k."""
        if isinstance(key, tuple):
            return int(key[0]) * self.n_units + self._row_of[int(key[1])]
        return self._row_of[int(key)]

    def store(self) -> tuple:
        """The kernel's view of the tables (rebuilt after ``reserve`` grew them)."""
        return (
            self.q,
            self.row_slot,
            self.row_code,
            self.n_rows,
            self.index,
            self.clocks,
            self.runs,
            self.used,
            self.n_used,
            self.tk,
            self.tu,
            self.hm,
            self.sc,
            self.gens,
        )

    def reserve(self, extra: int) -> None:
        """Room for ``extra`` more rows (an episode of T steps adds at most 2 T + 2)."""
        need = int(self.n_rows[0]) + int(extra)
        cap = self.q.shape[0]
        if need <= cap:
            return
        while cap < need:
            cap *= 2
        n = int(self.n_rows[0])
        q = np.empty((cap, self.q.shape[1]))
        q[:n] = self.q[:n]
        row_slot = np.empty(cap, np.int64)
        row_slot[:n] = self.row_slot[:n]
        row_code = np.empty(cap, np.int64)
        row_code[:n] = self.row_code[:n]
        self.q, self.row_slot, self.row_code = q, row_slot, row_code

    def _code(self, state: tuple[int, ...]) -> int:
        code = 0
        for unit in state:
            code = code * self.n_units + self._row_of[int(unit)]
        return code

    def _state(self, code: int) -> tuple[int, ...]:
        rows = []
        for _ in range(self.top_n):
            code, r = divmod(code, self.n_units)
            rows.append(int(self.ids[r]))
        return tuple(reversed(rows))

    def from_python(self) -> None:
        """Rebuild the tables from the option objects (they are the truth now)."""
        self.n_rows[0] = 0
        self.index.clear()
        self.clocks[:] = 0
        self.runs[:] = -1
        self.n_used[0] = 0
        for key, opt in self.options.items():
            slot = self.slot(key)
            self.used[self.n_used[0]] = slot
            self.n_used[0] += 1
            learner = opt.learner
            states = learner.states()
            self.reserve(len(states))
            codes = np.array([self._code(s) for s in states], np.int64)
            _fill_rows(self.store(), slot, codes, learner._q[: len(states)], self.span)
            self.clocks[slot] = learner.steps
            self.runs[slot] = opt.episodes
            if learner._rng is not self._gens[slot]:
                self._gens[slot] = learner._rng
                self.gens[slot] = learner._rng
        self.stale = False
        self.dirty = False

    def to_python(self) -> None:
        """Bring the option objects up to the kernel's tables (creating, in the order of
        their first run, those first run in the kernel)."""
        if not self.dirty:
            return
        n = int(self.n_rows[0])
        slots = self.row_slot[:n]
        order = np.argsort(slots, kind="stable")
        starts = np.searchsorted(slots[order], np.arange(self.clocks.shape[0] + 1))
        for slot in self.used[: self.n_used[0]].tolist():
            opt = self.options.option(*self.key(slot))
            learner = opt.learner
            rows = order[starts[slot] : starts[slot + 1]]
            for r in rows[learner.n_states() :].tolist():
                learner._add_row(self._state(int(self.row_code[r])))
            learner._q[: rows.shape[0]] = self.q[rows]
            learner.steps = int(self.clocks[slot])
            learner._rng = self._gens[slot]
            opt.episodes = int(self.runs[slot])
        self.dirty = False

    def args(self, params: tuple, velocities: np.ndarray) -> tuple:
        """``(store, params, velocities)`` for ``_options_episode`` (sync first)."""
        if self.stale:
            self.from_python()
        return (self.store(), params, velocities)


class CompiledActions:
    """The options of an A1 or TF agent's ``HighLevelActions`` in the kernel's form: TF_ij
    and (A1) HC_k as ``CompiledOptions``, their parameters, their motor commands (for the
    world's motor basis, as ``options.MotorCommands`` computes them) and the percept's
    arrays."""

    def __init__(self, actions: HighLevelActions, motor: MotorBasis) -> None:
        percept = self.percept = actions.percept
        ids = percept.ids
        n_units = int(ids.shape[0])
        tf = actions.tf
        tp, ts = tf.params, tf.params.sarsa_params()
        a0 = tf.a0
        self.tf_vel = np.stack(
            [motor.velocities(tf_actions(i, tp.c_tf, a0))[:, None, :] for i in range(len(a0))]
        )
        n_tf = min(tp.top_n, n_units)
        self.tf = CompiledOptions(tf, len(a0), self.tf_vel.shape[1], n_tf, tp.max_steps, ids)
        self.tf_params = (
            *_learning(ts),
            int(tp.max_steps),
            int(tp.stall_limit or 0),
            n_tf,
        )
        self.use_hc = actions.hc is not None
        hp = actions.hc_params
        hs = hp.sarsa_params()
        n_hc = min(hp.top_n, n_units)
        self.hc_params = (
            *_learning(hs),
            int(hp.max_steps),
            n_hc,
            int(hp.c_w),
            float(hp.c_stop),
            float(hp.c_r1),
            float(hp.c_r2),
            hp.stop == "signed",
            bool(hp.end_on_exit),
            bool(hp.stop_when_stalled),
        )
        self.hc_vel = motor.velocities(np.asarray(a0, np.float64))[:, None, :]
        self.hc: CompiledOptions | None = None
        if self.use_hc:
            self.hc = CompiledOptions(actions.hc, 1, len(a0), n_hc, hp.max_steps, ids)
        self.window = np.zeros(max(int(hp.c_w), 1))
        self.top = np.empty(max(n_tf, n_hc), np.int64)

    def _stores(self) -> list[CompiledOptions]:
        return [self.tf] if self.hc is None else [self.tf, self.hc]

    def args(self, max_steps: int) -> tuple[tuple, tuple]:
        """``(tf, hc)`` for ``_options_episode``, room reserved for an episode of
        ``max_steps`` (TF-only: the TF tables stand in for the HC ones, never used)."""
        for store in self._stores():
            store.reserve(2 * int(max_steps) + 2)
        tf = self.tf.args(self.tf_params, self.tf_vel)
        hc = tf[:1] if self.hc is None else self.hc.args(self.hc_params, self.hc_vel)[:1]
        return tf, (*hc, self.hc_params, self.hc_vel)

    def percept_args(self) -> tuple:
        """``(W, ids, near, 1 / sigma^2, Top-n buffer, memo y, memo rows, memo)``: the
        percept's arrays as ``options.observe`` takes them (its memo is shared)."""
        p = self.percept
        return (
            p.W,
            p.ids,
            p.near,
            p.inv_sigma2,
            self.top,
            p._memo_y,
            p._memo_rows,
            p._memo,
        )

    def dirty(self) -> None:
        """The kernel has run: its tables are newer than the option objects'."""
        for store in self._stores():
            store.dirty = True

    def to_python(self, *, stale: bool = True) -> None:
        """Bring the option objects up to date. ``stale``: they may be changed, so the
        kernel rebuilds from them before it runs next; False for a reader that does not
        change them (a checkpoint), so the kernel's tables stay in use."""
        for store in self._stores():
            store.to_python()
            if stale:
                store.stale = True


def _learning(sp: SarsaParams) -> tuple:
    """A ``SarsaParams`` as the option kernels take it: (alpha, gamma, lambda, eps0,
    eps_inf, half_life, threshold, replacing, q_init)."""
    return (
        float(sp.alpha),
        float(sp.gamma),
        float(sp.lambda_),
        float(sp.epsilon0),
        float(sp.epsilon_inf),
        float(sp.half_life),
        float(sp.trace_threshold),
        bool(sp.replacing),
        float(sp.q_init),
    )
