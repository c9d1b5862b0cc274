"""Places, paths and gateways from A1 traces (soda.learn.places), by hand."""

from __future__ import annotations

import numpy as np
import pytest

from soda.learn.navigation import EpisodeTrace, StateCoding
from soda.learn.places import (
    END,
    PATH,
    PLACE,
    Abstraction,
    action_instances,
    build_abstraction,
    decision_node,
    find_runs,
    kmeans_split,
    node_name,
    winner_of,
)


def make_trace(winners, actions, lengths):
    """A trace whose decision k began in ``winners[k]`` with action ``actions[k]`` and ran
    ``lengths[k]`` primitive steps; pose x = step index / 100."""
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64)
    n = int(np.sum(lengths)) + 1
    poses = np.zeros((n, 3))
    poses[:, 0] = np.arange(n) / 100.0
    return EpisodeTrace(
        poses=poses,
        decision_steps=starts,
        decision_winners=np.asarray(winners, np.int64),
        decision_actions=np.asarray(actions, np.int64),
        hc_steps=np.full(len(winners), -1, np.int64),
    )


# corridor (10 -> 11 -> 12), turn at the junction (12 -> 20 -> 21), corridor to the goal
WINNERS = [10, 11, 12, 20, 21, 30]
ACTIONS = [0, 0, 1, 1, 0, 0]
LENGTHS = [100, 90, 5, 6, 110, 95]


def test_action_instances_lengths_and_ends():
    inst = action_instances([make_trace(WINNERS, ACTIONS, LENGTHS)])
    assert [a.length for a in inst] == LENGTHS
    assert [a.end_node for a in inst] == [11, 12, 20, 21, 30, END]
    assert inst[-1].cut and not inst[0].cut
    assert inst[1].start_pose[0] == pytest.approx(1.0)
    assert inst[-1].end_pose[0] == pytest.approx(sum(LENGTHS) / 100.0)


def test_kmeans_split_by_hand():
    # centres start at 5 and 110; {5, 6} vs {90, 100, 110}: 5.5 and 100, theta 52.75
    sp = kmeans_split([100, 90, 5, 6, 110])
    assert (sp.short_centre, sp.long_centre) == (5.5, 100.0)
    assert sp.threshold == 52.75
    assert (sp.n_short, sp.n_long) == (2, 3)
    assert sp.is_long(53) and not sp.is_long(52)
    # centres 0 | 10, cut 5: {0, 4} vs {6, 10}, centres 2 and 8, cut 5 again
    sp = kmeans_split([0, 4, 6, 10])
    assert sp.threshold == 5.0 and (sp.n_short, sp.n_long) == (2, 2)


def test_kmeans_split_needs_two_lengths():
    with pytest.raises(ValueError, match="two different action lengths"):
        kmeans_split([7, 7, 7])
    with pytest.raises(ValueError, match="two different"):
        kmeans_split([3])


def test_runs_break_on_progress_vector_and_short_actions():
    inst = action_instances([make_trace([1, 2, 3, 4, 5], [0, 0, 2, 2, 0], [80, 80, 80, 3, 80])])
    sp = kmeans_split([a.length for a in inst if not a.cut])
    runs = find_runs(inst, sp)
    # [0, 1] along i = 0; [2] along i = 2 (same state 3 ends one and begins the other); [4] cut
    assert [r.instances for r in runs] == [(0, 1), (2,), (4,)]
    assert [(r.start, r.end) for r in runs] == [(1, 3), (3, 4), (5, END)]
    assert [r.action for r in runs] == [0, 2, 0]


def test_abstraction_by_hand():
    ab = build_abstraction([make_trace(WINNERS, ACTIONS, LENGTHS)])
    assert ab.split.threshold == 52.75
    assert ab.gateways == (10, 12, 21)
    assert [(p.start, p.end, p.action, p.states) for p in ab.paths] == [
        (10, 12, 0, (10, 11)),
        (21, END, 0, (21, 30)),
    ]
    assert [(q.states, q.exits, q.entries) for q in ab.places] == [
        ((10,), (10,), ()),
        ((12, 20, 21), (21,), (12,)),
    ]
    assert ab.element_of[11] == (PATH, 0)
    assert ab.element_of[30] == (PATH, 1)
    assert ab.element_of[20] == (PLACE, 1)
    roles = ab.gateway_roles()
    assert roles[12] == {"begins": 0, "ends": 1, "begin_actions": [], "end_actions": [0]}
    assert roles[21]["begins"] == 1 and roles[21]["ends"] == 0
    assert ab.mean_pose(11)[0] == pytest.approx(1.0)


def test_conflicting_state_goes_where_seen_most():
    # state 11 is a path interior twice and the start of a short action once
    t1 = make_trace(WINNERS, ACTIONS, LENGTHS)
    t2 = make_trace([10, 11, 12, 20, 21, 30], ACTIONS, LENGTHS)
    t3 = make_trace([40, 11, 41], [1, 1, 0], [4, 5, 100])
    ab = build_abstraction([t1, t2, t3])
    assert ab.element_of[11] == (PATH, 0)
    assert ab.paths[0].traversals == 2


def test_assign_units_nearest_prototype():
    ab = build_abstraction([make_trace(WINNERS, ACTIONS, LENGTHS)])
    W = np.array([[0.0, 0.0], [10.0, 0.0], [9.0, 0.5], [0.4, 0.1]])
    ids = [11, 20, 99, 98]  # 99 nearest 20 (place 1), 98 nearest 11 (path 0)
    ab.assign_units(W, ids)
    assert ab.element_of[99] == (PLACE, 1)
    assert ab.element_of[98] == (PATH, 0)
    fresh = build_abstraction([make_trace(WINNERS, ACTIONS, LENGTHS)])
    with pytest.raises(ValueError, match="no unit"):
        fresh.assign_units(W[:2], [500, 501])


def with_headings(trace, headings):
    """``trace`` with the heading of every step of decision k set to ``headings[k]``."""
    poses = trace.poses.copy()
    bounds = [*trace.decision_steps.tolist(), len(poses)]
    for k, th in enumerate(headings):
        poses[bounds[k] : bounds[k + 1], 2] = th
    return EpisodeTrace(
        poses, trace.decision_steps, trace.decision_winners, trace.decision_actions, trace.hc_steps
    )


def test_state_nodes_tell_a_unit_apart_by_heading():
    """Unit 11 is a path interior heading east (compass 0) and a place state heading west
    (compass 4): winner nodes put it in one element (a tie goes to the place, so the path
    loses it), state nodes in both."""
    east = with_headings(make_trace(WINNERS, ACTIONS, LENGTHS), [0.0] * 6)
    west = with_headings(make_trace([40, 11, 41], [1, 1, 0], [4, 5, 100]), [np.pi] * 3)
    coding = StateCoding(0.0, 0.0, None)
    inst = action_instances([east], coding=coding)
    assert [a.start_node for a in inst] == [(0, w) for w in WINNERS]
    assert [a.end_node for a in inst][-2:] == [(0, 30), END]
    assert decision_node(west, 1, coding) == (4, 11) and decision_node(west, 1, None) == 11
    by_winner = build_abstraction([east, west])
    assert by_winner.element_of[11][0] == PLACE and 11 not in by_winner.paths[0].states
    ab = build_abstraction([east, west], coding=coding)
    assert ab.nodes == "state" and ab.node((1, 4, 11)) == (4, 11)
    assert ab.element_of[(0, 11)] == (PATH, 0) and (0, 11) in ab.paths[0].states
    assert ab.element_of[(4, 11)][0] == PLACE
    assert ab.element_of[(4, 11)] == ab.element_of[(4, 40)]  # joined by a short action
    assert ab.gateways[0] == (0, 10) and winner_of(ab.gateways[0]) == 10
    assert node_name((4, 11)) == "11 W" and node_name((2, 3, 1, 11)) == "11 N (3, 1)"
    doc = ab.summary()
    assert doc["nodes"] == "state" and doc["gateways"][0]["node"] == [0, 10]
    assert doc["gateways"][0]["winner"] == 10 and doc["paths"][0]["start"] == [0, 10]


def test_assign_state_nodes_bin_then_compass_then_prototype():
    """An unseen (compass, x-bin, y-bin, unit) takes the element of the seen node nearest in
    bin, then compass, then prototype (module docstring), so the heading beats the scan."""
    coding = StateCoding(0.0, 0.0, 10.0, 2, 1)
    seen = {(0, 0, 0, 1): (PLACE, 0), (2, 0, 0, 2): (PATH, 0), (2, 1, 0, 1): (PLACE, 1)}
    ab = Abstraction(None, [], [], (), [], [], dict(seen), coding=coding)  # type: ignore[arg-type]
    W = np.array([[0.0], [5.0], [0.2]])  # units 1, 2, 3: 3's scan is nearly 1's
    ab.assign_units(W, [1, 2, 3])
    assert len(ab.element_of) == 8 * 2 * 1 * 3
    assert ab.element_of[(2, 0, 0, 1)] == (PATH, 0)  # same bin, same compass: unit 2's
    assert ab.element_of[(1, 0, 0, 3)] == (PLACE, 0)  # compass 1: 0 and 2 tie, 1 nearest
    assert ab.element_of[(2, 1, 0, 3)] == (PLACE, 1)  # bin 1 first
    assert ab.element_of[(6, 1, 0, 2)] == (PLACE, 1)  # the only node in bin 1
    assert all(ab.element_of[k] == v for k, v in seen.items())


def test_no_traces_is_an_error():
    with pytest.raises(ValueError, match="no recorded episodes"):
        build_abstraction([])


def test_gateway_events_poses():
    ab = build_abstraction([make_trace(WINNERS, ACTIONS, LENGTHS)])
    ev = [(e["winner"], e["role"], e["action"], e["pose"][0]) for e in ab.gateway_events()]
    # run 0 begins at step 0 in 10, ends at step 190 in 12; run 1 begins at 201 in 21 (cut)
    assert ev == [(10, "begin", 0, 0.0), (12, "end", 0, 1.9), (21, "begin", 0, 2.01)]


def test_kmeans_split_on_log_lengths_by_hand():
    # ln: {ln 10, ln 10} vs {ln 1000}: centres 10 and 1000, theta = sqrt(10 * 1000) = 100
    sp = kmeans_split([10, 10, 1000], log=True)
    assert sp.short_centre == pytest.approx(10.0) and sp.long_centre == pytest.approx(1000.0)
    assert sp.threshold == pytest.approx(100.0) and sp.to_json()["scale"] == "log"
    # the linear split of the same lengths: midpoint of 10 and 1000
    assert kmeans_split([10, 10, 1000]).threshold == 505.0
    with pytest.raises(ValueError, match="lengths > 0"):
        kmeans_split([0, 5, 9], log=True)


def test_moving_lengths_leave_out_stalled_steps_by_hand():
    """A 600-step action of which 590 steps stall (the pose repeats: the simulator reverts a
    blocked move whole) is long by tau and short by its 10 moving steps."""
    tr = make_trace(WINNERS, ACTIONS, [100, 90, 5, 600, 110, 95])
    s = int(tr.decision_steps[3])
    tr.poses[s + 10 : s + 601] = tr.poses[s + 10]  # steps 10..599 of action 3 stalled
    inst = action_instances([tr])
    assert [a.moving for a in inst] == [100, 90, 5, 10, 110, 95]
    by_tau = build_abstraction([tr])
    assert by_tau.split.n_long == 1 and by_tau.lengths == "steps"  # only the stalled one
    ab = build_abstraction([tr], moving_lengths=True)
    # 5 and 10 short, 90-110 long: the corridor runs again, gateways where they begin/end
    assert ab.lengths == "moving" and ab.summary()["split"]["lengths"] == "moving"
    assert (ab.split.n_short, ab.split.n_long) == (2, 3)
    assert [(r.start, r.end) for r in ab.runs] == [(10, 12), (21, END)]
    assert ab.gateways == (10, 12, 21)
