"""Places, paths and gateways from recorded A1 actions (Sec. 7.2.2, Fig. 7.1): the A2 layer's map.

The thesis proposes (Sec. 7.2.2), and never builds, a topological abstraction of SODA's
distinctive states in the manner of the Hybrid SSH: "identifying the dstates that begin or
end sequences of one or more long actions, all of which begin by trajectory-following along
the same progress vector. These starting states would be labeled as gateways; the sequences
of long actions (and associated dstates) that connect them would be labeled as path
segments; and the groups of dstates and small actions that connect the path segments
together would become places." This module builds that abstraction from recorded episodes
(``navigation.EpisodeTrace``) of an A1 agent; ``soda.learn.a2`` learns options over it.

**A1 action instances.** Action ``k`` of a trace began at ``poses[s_k]``, ``s_k =
decision_steps[k]``, in distinctive state ``w_k`` (its *node*, below), with progress
vector ``i_k = decision_actions[k]`` (the ``i`` of TF_ij), and ran

    tau_k = s_{k+1} - s_k                     primitive steps (the last: T - s_k)

ending in ``w_{k+1}`` (the last action of an episode ends in the episode's end, ``END``).

**Nodes: what names a distinctive state.** By default its winner ``decision_winners[k]``
(a distinctive state is named by its GNG unit, as in Fig. 6.3). With a ``StateCoding``
(``build_abstraction(coding=...)``, an option, not the thesis's text) it is the navigation
state without its stall bit, ``(compass, winner)`` or ``(compass, x-bin, y-bin, winner)``
(Sec. 6.1, 6.3), read off the pose where the decision began: what the A1 learner itself
tells apart. Measured cause: with 21-49 units, one unit wins in several corridors (on the
T-Maze, GNG 0's corridor gateways have a pose spread of 0.9-1.2 m; on aces4 one unit is a
gateway in several corridors), and facing north and facing south along a corridor look
alike to the laser but not to the compass.
Of those, ``m_k`` moved the robot: a stalled step is reverted whole by the simulator (Stage's
rule), so the robot's stall bit (part of its navigation state, Sec. 6.1) is on exactly at
the steps whose pose equals the one before.

**Long and short (the thesis: k-means, k = 2).** ``kmeans_split``: Lloyd's k-means on the
one-dimensional lengths ``tau`` (not their logarithm: the thesis says "cluster ... into two
sets"), centres started at the smallest and largest length and iterated until the
assignment is stable; an instance is *long* iff it is nearer the larger centre, i.e.
``tau > theta = (c_short + c_long) / 2``. Our A1 lengths are heavy-tailed (an HC step that
runs to its cap takes 1,000-2,000 steps), so on the linear scale the "long" cluster can be a
handful of such outliers; ``log_lengths`` clusters ``ln tau`` instead (``theta`` = the
geometric mean of the centres), an option, not the default. Those outliers are stalled: the
1,000-2,000-step actions spend 97-99 % of their steps pushing against a wall (the stall bit
on), travelling 0-2 m. ``moving_lengths`` clusters (and classifies) ``m_k``, the steps in
which the robot moved, instead of ``tau_k``: a length the robot itself can count (its stall
bit), and the HSSH's sense of a long *travel* action; an option (the text says only
"length"). **Decision:** the cut-off last action of every episode (ended by the goal test,
so its length is truncated) is classified by ``theta`` but does not enter the clustering.

**Runs, gateways, path segments.** A *run* is a maximal sequence of consecutive long
instances of one episode with the same progress vector ``i``. Its first instance's start
state and its last instance's end state are *gateways*; a run that the episode's end cuts
off ends in the pseudo-gateway ``END`` (the goal, for a successful episode).
**Decision (only successful episodes):** the abstraction is built from successful episodes
(a time-out wanders); ``traces_of`` keeps those. Where there are none (short runs), it may be
built from the time-outs' traces, each without its last action (cut by the time-out, so
neither its length nor its end is known); the experiment says so. A *path segment* is the set of runs with the
same (start gateway, end gateway); its distinctive states are the start gateway and the
runs' interior states (the start states of the instances after the first), its progress
vector the runs' most common ``i``.

**Places.** Every distinctive state seen that is not a path segment's interior state is a
place state; the *places* are the connected components of the graph whose edges are the
short instances (``w_k -- w_{k+1}``, both place states). Every gateway is in exactly one
place; a place's *exits* are its gateways that start a path segment, its *entries* those
that end one. **Decision (conflicts):** a state seen both inside a path segment and
elsewhere goes to where it was seen most often (ties: the place); a gateway is always a
place state.

**Every node has an element.** ``Abstraction.assign_units`` puts each node never seen in
the traces into the element (place or path segment) of the nearest seen node: for winner
nodes, the seen unit whose prototype is nearest (squared Euclidean distance in scan space);
for state nodes, **Decision:** the nearest in position bin (Manhattan distance in bins),
then in compass (sectors apart, circularly), then in prototype, in that order (the bin and
the heading say more about where the robot is than an aliased scan does). So the A2
options' initiation sets cover every state the A1 learner can be in.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Hashable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from soda.learn.navigation import EpisodeTrace, StateCoding
from soda.sim.sensors import COMPASS_POINTS

END = -1
"""The pseudo-gateway at the end of an episode (its goal, for a successful one)."""
PLACE = "place"
PATH = "path"
NODES = ("winner", "state")
"""What can name a distinctive state (module docstring, "Nodes")."""

Node = Hashable
"""A distinctive state as the abstraction names it: a winner (int), or the navigation state
without its stall bit (a tuple ending in the winner; module docstring, "Nodes")."""


def node_of(state: Sequence[int], coding: StateCoding | None) -> Node:
    """The node of navigation state ``state`` (``(stall, compass[, x-bin, y-bin], winner)``)."""
    return int(state[-1]) if coding is None else tuple(int(v) for v in state[1:])


def winner_of(node: Node) -> int:
    """The GNG unit of a node (``END`` for ``END``)."""
    return int(node[-1]) if isinstance(node, tuple) else int(node)  # type: ignore[index]


def node_name(node: Node) -> str:
    """``"17"``, ``"17 N"`` or ``"17 N (2, 1)"``: unit, heading, position bin."""
    if not isinstance(node, tuple):
        return str(node)
    text = f"{node[-1]} {COMPASS_POINTS[node[0]]}"
    return text + (f" ({node[1]}, {node[2]})" if len(node) == 4 else "")


def node_json(node: Node) -> int | list[int]:
    return list(node) if isinstance(node, tuple) else int(node)  # type: ignore[call-overload]


@dataclass(frozen=True)
class ActionInstance:
    """One A1 action of a recorded episode."""

    episode: int
    """Index of the trace among those given."""
    index: int
    """k: its place in the episode's sequence of decisions."""
    action: int
    """i: the progress vector of its TF_ij."""
    start_node: Node
    end_node: Node
    """The next decision's node, or ``END`` for the episode's last action."""
    length: int
    """tau: primitive steps, TF and HC together."""
    moving: int
    """m: those of its steps in which the robot moved (the stall bit off)."""
    start_pose: tuple[float, float, float]
    end_pose: tuple[float, float, float]

    @property
    def cut(self) -> bool:
        """The episode ended inside it (its length is truncated)."""
        return self.end_node == END

    def size(self, moving: bool) -> int:
        """The length the k-means splits: ``m`` (``moving``) or ``tau``."""
        return self.moving if moving else self.length


def action_instances(
    traces: Sequence[EpisodeTrace],
    successful: Sequence[bool] | None = None,
    coding: StateCoding | None = None,
) -> list[ActionInstance]:
    """Every A1 action of every trace (see the module docstring for ``tau_k``); the last
    action of a trace marked unsuccessful (ended by the time-out) is left out. ``coding``:
    nodes are navigation states (module docstring, "Nodes"), else winners."""
    out = []
    for e, tr in enumerate(traces):
        starts = np.asarray(tr.decision_steps, np.int64)
        n_poses = len(tr.poses)
        for k, s in enumerate(starts.tolist()):
            last = k == len(starts) - 1
            if last and successful is not None and not successful[e]:
                break
            stop = n_poses - 1 if last else int(starts[k + 1])
            out.append(
                ActionInstance(
                    episode=e,
                    index=k,
                    action=int(tr.decision_actions[k]),
                    start_node=decision_node(tr, k, coding),
                    end_node=END if last else decision_node(tr, k + 1, coding),
                    length=stop - int(s),
                    moving=_moving_steps(tr.poses, int(s), stop),
                    start_pose=tuple(float(v) for v in tr.poses[s]),  # type: ignore[arg-type]
                    end_pose=tuple(float(v) for v in tr.poses[stop]),  # type: ignore[arg-type]
                )
            )
    return out


def decision_node(trace: EpisodeTrace, k: int, coding: StateCoding | None) -> Node:
    """The node decision ``k`` of a trace began in: its winner, or its navigation state
    without the stall bit, read off the pose where it began."""
    w = int(trace.decision_winners[k])
    if coding is None:
        return w
    return node_of(coding.state(trace.poses[int(trace.decision_steps[k])], False, w), coding)


def _moving_steps(poses: np.ndarray, start: int, stop: int) -> int:
    """Steps ``start .. stop-1`` after which the pose changed (a stalled step leaves it as it
    was: the simulator reverts a blocked move whole)."""
    p = poses[start : stop + 1]
    return int(np.any(p[1:] != p[:-1], axis=1).sum())


@dataclass(frozen=True)
class LengthSplit:
    """The k-means (k = 2) split of A1 action lengths into short and long."""

    short_centre: float
    long_centre: float
    iterations: int
    n_short: int
    n_long: int
    cut: float | None = None
    """theta when not the centres' midpoint (log-length k-means: their geometric mean)."""

    @property
    def threshold(self) -> float:
        """theta: an action of ``tau > theta`` primitive steps is long."""
        return self.cut if self.cut is not None else 0.5 * (self.short_centre + self.long_centre)

    def is_long(self, length: float) -> bool:
        return float(length) > self.threshold

    def to_json(self) -> dict[str, Any]:
        return {
            "short_centre_steps": self.short_centre,
            "long_centre_steps": self.long_centre,
            "threshold_steps": self.threshold,
            "n_short": self.n_short,
            "n_long": self.n_long,
            "iterations": self.iterations,
            "scale": "linear" if self.cut is None else "log",
        }


def kmeans_split(
    lengths: Iterable[float], max_iter: int = 100, *, log: bool = False
) -> LengthSplit:
    """Lloyd's k-means, k = 2, on 1-D lengths: centres start at min and max; each point goes
    to the nearer centre (a tie: short); centres = cluster means; until no point moves.
    ``log``: cluster ``ln tau`` instead (the centres and threshold are then reported back in
    steps, ``exp`` of the log-space values)."""
    x = np.asarray(list(lengths), dtype=np.float64)
    if log:
        if x.size and float(x.min()) <= 0:
            raise ValueError("log-length k-means needs lengths > 0")
        s = kmeans_split(np.log(x), max_iter)
        lo, hi = math.exp(s.short_centre), math.exp(s.long_centre)
        return LengthSplit(lo, hi, s.iterations, s.n_short, s.n_long, math.sqrt(lo * hi))
    if x.size < 2 or float(x.min()) == float(x.max()):
        raise ValueError(
            f"k-means needs at least two different action lengths to split, got {x.tolist()}"
        )
    c = np.array([x.min(), x.max()])
    long = x > c.mean()
    it = 0
    while it < max_iter:
        it += 1
        c = np.array([x[~long].mean(), x[long].mean()])
        new = np.abs(x - c[1]) < np.abs(x - c[0])
        if np.array_equal(new, long):
            break
        long = new
    return LengthSplit(float(c[0]), float(c[1]), it, int((~long).sum()), int(long.sum()))


@dataclass(frozen=True)
class Run:
    """A maximal sequence of consecutive long actions of one episode with one progress vector."""

    episode: int
    action: int
    instances: tuple[int, ...]
    """Indices into the instance list."""
    start: Node
    end: Node
    states: tuple[Node, ...]
    """The start states of its instances (the first is the start gateway)."""


def find_runs(
    instances: Sequence[ActionInstance], split: LengthSplit, *, moving: bool = False
) -> list[Run]:
    """The runs of long actions (module docstring), episode by episode, in order; ``moving``:
    an instance's length is ``m``, its moving steps."""
    runs: list[Run] = []
    cur: list[int] = []

    def close() -> None:
        if cur:
            first, last = instances[cur[0]], instances[cur[-1]]
            states = tuple(instances[k].start_node for k in cur)
            runs.append(
                Run(
                    first.episode,
                    first.action,
                    tuple(cur),
                    first.start_node,
                    last.end_node,
                    states,
                )
            )
            cur.clear()

    for k, inst in enumerate(instances):
        prev = instances[cur[-1]] if cur else None
        if prev is not None and (inst.episode != prev.episode or inst.action != prev.action):
            close()
        if split.is_long(inst.size(moving)):
            cur.append(k)
        else:
            close()
    close()
    return runs


@dataclass
class PathSegment:
    """The runs between two gateways (Sec. 7.2.2)."""

    id: int
    start: Node
    """Start gateway."""
    end: Node
    """End gateway (or ``END``)."""
    action: int
    """The runs' most common progress vector i."""
    states: tuple[Node, ...]
    """Its distinctive states: the start gateway, then the interior states in order of first
    visit. Interior states assigned to another element (conflicts) are left out."""
    traversals: int
    """Runs seen."""
    a1_actions: float
    """Mean long actions per run."""


@dataclass
class Place:
    """A group of distinctive states joined by short actions (Sec. 7.2.2)."""

    id: int
    states: tuple[Node, ...]
    exits: tuple[Node, ...]
    """Gateways in it that start a path segment."""
    entries: tuple[Node, ...]
    """Gateways in it that end a path segment."""


@dataclass
class Abstraction:
    """Places, path segments and gateways over the distinctive states (nodes)."""

    split: LengthSplit
    instances: list[ActionInstance]
    runs: list[Run]
    gateways: tuple[Node, ...]
    paths: list[PathSegment]
    places: list[Place]
    element_of: dict[Node, tuple[str, int]]
    """Node -> (``"place"`` or ``"path"``, id): every node seen (and, after
    ``assign_units``, every node of the feature set)."""
    poses: dict[Node, list[tuple[float, float, float]]] = field(default_factory=dict)
    """Node -> the poses where a recorded decision began in it."""
    lengths: str = "steps"
    """What the split clustered: ``"steps"`` (tau) or ``"moving"`` (m, the moving steps)."""
    coding: StateCoding | None = None
    """Nodes are navigation states read with this coding; None: winners (module docstring)."""

    @property
    def nodes(self) -> str:
        """``"winner"`` or ``"state"``: what names a distinctive state."""
        return "winner" if self.coding is None else "state"

    def node(self, state: Sequence[int]) -> Node:
        """The node of the navigation state ``state`` (``node_of``)."""
        return node_of(state, self.coding)

    def is_long(self, a: ActionInstance) -> bool:
        """Instance ``a`` is long under this abstraction's split (and what it clustered)."""
        return self.split.is_long(a.size(self.lengths == "moving"))

    def place_of(self, node: Node) -> Place | None:
        kind, k = self.element_of.get(node, (None, -1))
        return self.places[k] if kind == PLACE else None

    def mean_pose(self, node: Node) -> tuple[float, float, float] | None:
        """Mean (x, y) and circular-mean heading of the decisions begun in ``node``."""
        p = self.poses.get(node)
        if not p:
            return None
        a = np.asarray(p)
        th = float(np.arctan2(np.sin(a[:, 2]).mean(), np.cos(a[:, 2]).mean()))
        return float(a[:, 0].mean()), float(a[:, 1].mean()), th

    def gateway_roles(self) -> dict[Node, dict[str, Any]]:
        """Per gateway: runs it begins, runs it ends, the progress vectors of those runs."""
        out: dict[Node, dict[str, Any]] = {
            g: {"begins": 0, "ends": 0, "begin_actions": [], "end_actions": []}
            for g in self.gateways
        }
        for r in self.runs:
            if r.start in out:
                out[r.start]["begins"] += 1
                out[r.start]["begin_actions"].append(r.action)
            if r.end in out:
                out[r.end]["ends"] += 1
                out[r.end]["end_actions"].append(r.action)
        return out

    def gateway_events(self) -> list[dict[str, Any]]:
        """Every time a run began or ended in a gateway: ``{"node", "winner" (its unit),
        "role" ("begin" | "end"), "action" (the run's i), "pose" (x, y, theta where it began
        or ended), "other_pose" (where the run ended or began), "run"}``; a run cut by the
        episode's end has no end event."""
        out = []
        for k, r in enumerate(self.runs):
            first, last = self.instances[r.instances[0]], self.instances[r.instances[-1]]
            ends = [(r.start, "begin", first.start_pose, last.end_pose)]
            if r.end != END:
                ends.append((r.end, "end", last.end_pose, first.start_pose))
            for node, role, pose, other in ends:
                out.append(
                    {
                        "node": node,
                        "winner": winner_of(node),
                        "role": role,
                        "action": r.action,
                        "pose": pose,
                        "other_pose": other,
                        "run": k,
                    }
                )
        return out

    def all_nodes(self, ids: Sequence[int]) -> list[Node]:
        """Every node of a feature set with stable unit ids ``ids``: the units, or every
        (compass[, x-bin, y-bin], unit) of the coding."""
        units = [int(u) for u in ids]
        if self.coding is None:
            return units
        return [(*where, u) for where in self.coding.places() for u in units]

    def assign_units(self, W: np.ndarray, ids: Sequence[int]) -> None:
        """Give every node of the feature set (prototypes ``W``, rows in the order of the
        stable ids ``ids``) an element: its own if seen, else the nearest seen node's (module
        docstring, "Every node has an element")."""
        row = {int(u): k for k, u in enumerate(ids)}
        W = np.asarray(W, np.float64)
        nodes = self.all_nodes(ids)
        seen = [v for v in nodes if v in self.element_of]
        if not seen:
            raise ValueError("no unit of this feature set appears in the abstraction")
        unseen = [v for v in nodes if v not in self.element_of]
        if not unseen:
            return
        Ws = W[[row[winner_of(v)] for v in seen]]
        if self.coding is None:
            far = np.zeros((len(unseen), len(seen)), np.int64)
        else:  # (bins apart, sectors apart) first, as one lexicographic integer key
            S = np.asarray([v[:-1] for v in seen], np.int64)  # type: ignore[index]
            U = np.asarray([v[:-1] for v in unseen], np.int64)  # type: ignore[index]
            n_c = len(COMPASS_POINTS)
            dc = np.abs(U[:, None, 0] - S[None, :, 0]) % n_c
            dc = np.minimum(dc, n_c - dc)
            db = np.abs(U[:, None, 1:] - S[None, :, 1:]).sum(axis=2) if S.shape[1] > 1 else 0
            far = db * n_c + dc  # a bin apart outweighs any compass difference
        for k, v in enumerate(unseen):
            key = far[k]
            cand = np.flatnonzero(key == key.min())
            d = ((Ws[cand] - W[row[winner_of(v)]]) ** 2).sum(axis=1)
            self.element_of[v] = self.element_of[seen[int(cand[int(np.argmin(d))])]]

    def summary(self) -> dict[str, Any]:
        """The abstraction as JSON: the split, gateways (mean pose, roles), segments, places;
        nodes as ``node_json`` writes them."""
        roles = self.gateway_roles()
        nj = node_json
        return {
            "split": self.split.to_json() | {"lengths": self.lengths},
            "nodes": self.nodes,
            "instances": len(self.instances),
            "runs": len(self.runs),
            "gateways": [
                {
                    "winner": winner_of(g),
                    "node": nj(g),
                    "name": node_name(g),
                    "mean_pose": self.mean_pose(g),
                    **roles[g],
                }
                for g in self.gateways
            ],
            "paths": [
                {
                    "id": p.id,
                    "start": nj(p.start),
                    "end": nj(p.end),
                    "action": p.action,
                    "states": [nj(v) for v in p.states],
                    "traversals": p.traversals,
                    "a1_actions_mean": p.a1_actions,
                }
                for p in self.paths
            ],
            "places": [
                {
                    "id": q.id,
                    "states": [nj(v) for v in q.states],
                    "exits": [nj(v) for v in q.exits],
                    "entries": [nj(v) for v in q.entries],
                }
                for q in self.places
            ],
        }


def traces_of(
    results: Iterable[dict[str, Any]], *, failed_if_none: bool = False
) -> tuple[list[EpisodeTrace], list[bool]]:
    """The recorded *successful* episodes of agents' results (``e6_common.run_agent_task``),
    in agent and episode order, and their success flags. ``failed_if_none``: if none was
    successful, every recorded episode (flagged unsuccessful)."""
    out, ok = [], []
    results = list(results)
    for r in results:
        for k in sorted(r.get("traces", {}), key=int):
            if r["log"]["success"][int(k)]:
                out.append(EpisodeTrace.from_json(r["traces"][k]))
                ok.append(True)
    if not out and failed_if_none:
        for r in results:
            for k in sorted(r.get("traces", {}), key=int):
                out.append(EpisodeTrace.from_json(r["traces"][k]))
                ok.append(False)
    return out, ok


def policy_traces(agent: Any, episodes: int) -> tuple[list[EpisodeTrace], list[bool]]:
    """``episodes`` greedy episodes of a learned A1 agent (``NavigationAgent.greedy_episode``:
    nothing learned, only the world's noise moves on) and their success flags: traces for
    ``build_abstraction`` when an agent's learning episodes were not recorded (the lab)."""
    eps = [agent.greedy_episode(record=True) for _ in range(int(episodes))]
    return [e.trace for e in eps], [bool(e.success) for e in eps]


def build_abstraction(
    traces: Sequence[EpisodeTrace],
    successful: Sequence[bool] | None = None,
    *,
    log_lengths: bool = False,
    moving_lengths: bool = False,
    coding: StateCoding | None = None,
) -> Abstraction:
    """Places, path segments and gateways from recorded A1 episodes (module docstring);
    ``successful`` (default: all) flags each trace (see ``action_instances``);
    ``log_lengths``: the k-means on ``ln tau`` (``kmeans_split``); ``moving_lengths``: on
    the moving steps ``m`` instead of ``tau`` (with ``log_lengths``: on ``ln m``);
    ``coding``: nodes are the agent's navigation states read with it (``NavigationAgent.
    coding``), else winners (module docstring, "Nodes")."""
    if not traces:
        raise ValueError("no recorded episodes to build places, paths and gateways from")
    inst = action_instances(traces, successful, coding)
    lengths = [a.size(moving_lengths) for a in inst if not a.cut]
    if log_lengths:
        lengths = [n for n in lengths if n > 0]  # an action that never moved is short
    split = kmeans_split(lengths, log=log_lengths)
    runs = find_runs(inst, split, moving=moving_lengths)
    gateways = sorted({r.start for r in runs} | {r.end for r in runs if r.end != END})
    gate = set(gateways)

    # Votes for each non-gateway state: interior of path (start, end), or place.
    by_key: dict[tuple[int, int], list[Run]] = {}
    for r in runs:
        by_key.setdefault((r.start, r.end), []).append(r)
    keys = sorted(by_key, key=lambda k: (by_key[k][0].episode, by_key[k][0].instances[0]))
    # One vote per decision begun in a non-gateway state: a run's interior, or a place.
    interior: dict[int, int] = {}  # instance index -> path segment
    for p, key in enumerate(keys):
        for r in by_key[key]:
            for k in r.instances[1:]:
                interior[k] = p
    votes: dict[Node, Counter] = {}
    for k, a in enumerate(inst):
        w = a.start_node
        if w not in gate:
            votes.setdefault(w, Counter())[
                (PATH, interior[k]) if k in interior else (PLACE, -1)
            ] += 1
    element: dict[Node, tuple[str, int]] = {}
    place_states = set(gate)
    for w, c in votes.items():
        best = max(c.values())
        if c[(PLACE, -1)] == best:
            place_states.add(w)
        else:
            kind_id = min(kk for kk, n in c.items() if n == best)
            element[w] = kind_id

    paths = []
    for p, key in enumerate(keys):
        rs = by_key[key]
        interior = [w for r in rs for w in r.states[1:] if element.get(w) == (PATH, p)]
        paths.append(
            PathSegment(
                id=p,
                start=key[0],
                end=key[1],
                action=Counter(r.action for r in rs).most_common(1)[0][0],
                states=(key[0], *dict.fromkeys(interior)),
                traversals=len(rs),
                a1_actions=float(np.mean([len(r.instances) for r in rs])),
            )
        )

    # Places: components of the short-action graph over the place states.
    parent = {w: w for w in place_states}

    def find(w: Node) -> Node:
        while parent[w] != w:
            parent[w] = parent[parent[w]]
            w = parent[w]
        return w

    for a in inst:
        if split.is_long(a.size(moving_lengths)) or a.end_node == END:
            continue
        u, v = a.start_node, a.end_node
        if u in parent and v in parent:
            ru, rv = find(u), find(v)
            if ru != rv:
                parent[max(ru, rv)] = min(ru, rv)
    order = list(dict.fromkeys([w for a in inst for w in (a.start_node, a.end_node)]))
    comps: dict[Node, list[Node]] = {}
    for w in order:
        if w in parent:
            comps.setdefault(find(w), []).append(w)
    starts = {p.start for p in paths}
    ends = {p.end for p in paths}
    places = []
    for q, members in enumerate(comps.values()):
        places.append(
            Place(
                q,
                tuple(members),
                tuple(w for w in members if w in starts),
                tuple(w for w in members if w in ends),
            )
        )
        for w in members:
            element[w] = (PLACE, q)

    poses: dict[Node, list[tuple[float, float, float]]] = {}
    for a in inst:
        poses.setdefault(a.start_node, []).append(a.start_pose)
    return Abstraction(
        split,
        inst,
        runs,
        tuple(gateways),
        paths,
        places,
        element,
        poses,
        "moving" if moving_lengths else "steps",
        coding,
    )
