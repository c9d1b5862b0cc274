"""A2: options over A1 that drive to gateways, and navigation over them (Sec. 7.2.2).

The thesis's proposed second level (Sec. 7.2.2, never built there): "Each gateway leaving a
place would have an associated option for reaching that gateway from any dstate within the
place (including the incoming gateways); likewise, each path segment would have an option
for reaching the end gateway from anywhere within the path segment", learned over A1 as the
thesis learns TF and HC over A0. The places, path segments and gateways come from
``soda.learn.places`` (built from an A1 agent's recorded episodes); every GNG unit is given an
element first (``Abstraction.assign_units``), so "the place" or "the path segment" of a
distinctive state is always defined. Distinctive states are the abstraction's *nodes*
(``places.node_of``): their winner, or (an option) the navigation state without its stall
bit; ``node(s)`` below.

**The A2 options** ``o = <I, beta, R, A1, pi>`` (Sec. 2.1.2):

- *gateway option* ``G(q, g)`` for each exit gateway ``g`` of each place ``q``:
  ``I = {s : element(node(s)) = q, node(s) != g}``;
- *path option* ``P(p)`` for each path segment ``p`` from gateway ``g0`` to ``g1``:
  ``I = {s : element(node(s)) = p or node(s) = g0}``; for a segment that ends in the
  episode's end (``places.END``) the target is the navigation goal.
- *direction option* ``D(g0, i)`` (``A2Params.path_options = "direction"``, an option, not
  the thesis's text): one per start gateway ``g0`` and progress vector ``i`` instead of one
  per segment: ``I = {s : element(node(s)) is one of those segments, or node(s) = g0}``,
  reached at *any* of their end gateways. Measured cause: from one gateway the same long
  action ends at one of several gateways as the noise has it (GNG 0's unit 17 began 9
  segments), so an option bound to one of them is left more often than reached.
- **Decision (no option there):** in a state where no gateway or path option can start (a
  place without exits, e.g. the goal's), the A2 actions are the four A1 actions themselves,
  each a one-A1-action "option" (``A1(i)``), so an A2 agent can always act.
- *A1 actions everywhere* (``A2Params.a1_actions``, an option, not the thesis's text): the
  four ``A1(i)`` are in every ``O(s)``, beside the gateway and path options, as the options
  framework keeps the primitive actions beside the options (Sutton, Precup & Singh 1999).
  Measured cause: where the recorded routes cross a stretch only in short actions (the
  T-Maze's stem on some GNGs), no gateway or path option leads through it, and the A2 agent
  reaches the goal only by chance inside another option. Each A1 action taken counts as an
  A2 action.

Termination ``beta`` after every A1 action: *reached* when the node is the target gateway
(for ``END``: the navigation goal was reached), except that a segment or direction option
whose targets include its own start gateway (a loop: its recorded long actions came back to
where they began) reaches that gateway only from another node (**Decision**, 2026-12-24:
else such an option over A0 ended after its first primitive step, the robot still on the
gateway, as the lab's demo showed; at T-Maze full scale with state nodes, 3 of GNG 0's 10
direction options and 2 of GNG 1's 14 are loops; the rule is Markov in the step's two
nodes, because a running option that had left and come back would have ended on arrival);
*left* when the new state is outside ``I``
and is not the target; *cap* after ``A2Params.max_a1`` A1 actions (a truncation, **Decision**:
the thesis states no cap; 30 A1 actions is more than the whole T-Maze route takes); and the
navigation goal or the episode's step budget cut any option off (the engine's cut-off,
``navigation.cut_off``): a cut option makes no backup, unless the goal is its target.

Pseudo-reward (**Decision**: the thesis states none for A2): the navigation reward of every
primitive step (0 goal, -1, -6 stall; ``navigation.step_reward``), summed over the A1 action
(``rho``, eq. 2.9), so each option learns to reach its gateway in the fewest primitive
steps, plus ``A2Params.fail_reward`` (-100) once when it terminates *left*. The option's
policy is Sarsa(lambda) over A1 with the A1 navigation state ``s = <stall, compass[, x-bin,
y-bin], winner>`` (``NavigationAgent.state``) and the four A1 actions:

    Q_o(s, a) += alpha e [rho + gamma^tau Q_o(s', a') - Q_o(s, a)]      (eq. 2.10; terminal:
                                                                        target rho (+ fail))

with the navigation learner's parameters (Sec. 6.1: ``alpha 0.1, gamma 1, lambda 0.9``, Q = 0,
epsilon 0.1 -> 0.01 with a half-life of 100,000 primitive steps on the A2 agent's clock).
The A1 actions run through the one engine (``NavigationAgent.act_steps`` over a
``GoalWatch``); their TF and HC options keep learning.

**Bootstrap from the recorded episodes** (``A2Agent.bootstrap``, ``A2Params.bootstrap``; an
option, not the thesis's text, which bootstraps only its proposed A0 re-learning "from its
traces"). Learned from nothing, every option must find its own route over the aliased
winners, and the A2 learner must try every option in every state, each try up to 30 A1
actions (measured: 13-24 % success after 300 episodes). Before any learning, both are
therefore seeded from the A1 episodes the abstraction was built from, rebuilt as the learner
saw them (``NavigationAgent.recorded_decisions``):

- *each option's table*: every recorded A1 action taken in the option's initiation set is a
  sample of the option's semi-MDP: terminal where the option would have ended there
  (``_status``: its target, with ``rho``; leaving ``I``, with ``rho + fail_reward``; the goal,
  for an option to the goal), a transition to the next recorded state otherwise; one cut by
  the goal under another target or by the time-out is left out, as it makes no backup when
  running;
- *the A2 learner's table* (after the options'): every stretch of a recorded episode that
  starts where an option can start, whose every recorded A1 action is one the seeded option
  would choose there (greedy on its table: intra-option learning's consistency condition,
  Sutton, Precup & Singh 1999), and that runs until that option would have ended, is an
  execution of the option, with the navigation reward summed over it; executions cut by
  the time-out, or by the goal on the way to another target, are left out. (Without the
  consistency condition, measured on one T-Maze GNG: every option looked as good as the A1
  agent's own route from every state, and the A2 agent looped through options that left
  after one A1 action, 4-14 % success.)

Each table is set to the *certainty-equivalent* values of its samples (``_seed``): the ``Q``
of the empirical semi-MDP, ``Q(s, a) = mean(rho + gamma^tau max_b Q(s', b))`` over the
samples of ``(s, a)``, by value iteration to convergence; an action without samples in a
seeded state, and every action of a state the records never met (the table's ``q_init``),
is set below every recorded value by the leave penalty, so a seeded option starts by doing
what the A1 agent did on its way to the option's target, the A2 learner by the options that
took it to the goal soonest, and neither explores a new state as if it were the best. Then
both learn on, as above, their epsilon clock going on from the A1 agent's (``nav.clock``):
the seeded tables are an experienced agent's, and a novice's epsilon of 0.1 per A1 action
made the seeded options cap out (measured on one T-Maze agent: 103 capped runs in 60
episodes and success falling from 100 % to 42 %; with the clock carried over, 19 and 92-100 %).

**Options over A0** (``A2Params.option_level = "A0"``, ``A2Agent.relearn_options_over_a0``):
the section's last paragraph, "once policies for these options have been learned using A1
actions ... replace each option with a new optimized version that operates over A0 actions.
Each optimized option's policy would be bootstrapped with action traces generated by the old
A1-based policy", so that the A2 actions "drive the robot directly to the gateways without
intermediate trajectory-following and hill-climbing". The same options (initiation set,
target, pseudo-reward: every primitive step's reward, ``fail_reward`` on *left*), but:

- the policy is Sarsa(lambda) over the same state and the four primitive actions of A0, one
  SMDP step per primitive step (``Q_o(s, a) += alpha e [r + gamma Q_o(s', a') - Q_o(s, a)]``);
- termination is tested after every primitive step, with the cap in primitive steps
  (``A2Params.max_a0``);
- *the traces*: the agent's own A1-level options, run in learning episodes with
  ``primitive=True``, give every primitive step as a one-step decision (state, A0 action,
  reward, next state). **Decision:** the A0 action of a TF step is its progress action
  ``a_i``: the A0 set has no corrected actions ``a_i + c_tf a_k`` (eq. 3.7), and this is the
  nearest (``NavigationAgent.primitive_of``). HC's steps are A0 actions already;
- *the bootstrap*: every recorded primitive step in an option's initiation set is a sample
  of its semi-MDP, seeded as the A1-level bootstrap seeds its tables (``_seed``: certainty-
  equivalent values, the unseen actions below them), then it learns on;
- the A2 navigation learner, the abstraction and the epsilon clock go on from the A1-level
  agent (the options keep their names and initiation sets, so its values stay meaningful).

**A2 navigation.** Sarsa(lambda) over the same state, one SMDP step per A2 action (its
``rho`` summed over every primitive step, discount ``gamma^tau``), the Sec. 6.1 parameters,
the epsilon clock in primitive steps. **Decision (a varying action set):** the available
options ``O(s)`` depend on the state; the learner has ``K = max_s |O(s)|`` actions and label
``a`` in ``s`` means option ``O(s)[a mod |O(s)|]`` (labels naming the same option learn the
same value), so no action is ever invalid.
"""

from __future__ import annotations

import json
from collections import Counter
from collections.abc import Generator, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from soda.learn.navigation import (
    DecisionLog,
    Episode,
    EpisodeTrace,
    GoalWatch,
    NavigationAgent,
    NavParams,
    RecordedDecision,
    staged_folder,
)
from soda.learn.options import drive, learner_seed
from soda.learn.places import END, PATH, PLACE, Abstraction, Node, node_name
from soda.learn.sarsa import SarsaLambda, smdp_return
from soda.sim.motor import A0

GATEWAY = "gateway"
"""Option kind: reach an exit gateway of the place."""
SEGMENT = "path"
"""Option kind: reach the end gateway of the path segment."""
A1_ACTION = "a1"
"""Option kind: one A1 action (where no gateway or path option can start)."""

REACHED, LEFT, CAP, GOAL, BUDGET, DONE = "reached", "left", "cap", "goal", "budget", "done"
"""How an A2 option ended (``A2Outcome.status``)."""

OPTION_LEVELS = ("A1", "A0")
"""What the gateway and path options act with (``A2Params.option_level``)."""


@dataclass(frozen=True)
class A2Params:
    """The A2 options' and navigation's parameters beyond Sec. 6.1's."""

    fail_reward: float = -100.0
    """Pseudo-reward added when an option leaves its initiation set (reward units)."""
    max_a1: int = 30
    """A1 actions after which an option is truncated."""
    nav: NavParams = field(default_factory=NavParams)
    """Sarsa(lambda) of the A2 navigation learner and of every option (Sec. 6.1)."""
    bootstrap: bool = False
    """Seed the options' and the A2 learner's tables from the recorded A1 episodes
    (``A2Agent.bootstrap``, which the caller runs); False: everything learns from nothing."""
    path_options: str = "segment"
    """``"segment"``: one option per path segment, to its end gateway (Sec. 7.2.2);
    ``"direction"``: one per (start gateway, progress vector), to any end gateway of the
    segments it groups (module docstring)."""
    option_level: str = "A1"
    """What the gateway and path options act with: ``"A1"``, the A1 actions (Sec. 7.2.2);
    ``"A0"``, the primitive actions (the section's last paragraph; module docstring, "Options
    over A0"). ``A2Agent.relearn_options_over_a0`` switches an agent from one to the other."""
    max_a0: int = 900
    """Primitive steps after which an option over A0 is truncated (**Decision**: ``max_a1``
    A1 actions of about 30 primitive steps each; E6.2's A1 actions take 28)."""
    a1_actions: bool = False
    """The four A1 actions in every state's ``O(s)`` beside the options (module docstring);
    False: only where no gateway or path option can start."""

    def __post_init__(self) -> None:
        if self.path_options not in ("segment", "direction"):
            raise ValueError(
                f"A2Params.path_options must be 'segment' or 'direction', got {self.path_options!r}"
            )
        if self.option_level not in OPTION_LEVELS:
            raise ValueError(
                f"A2Params.option_level must be one of {OPTION_LEVELS}, got {self.option_level!r}"
            )
        if not self.max_a1 >= 1:
            raise ValueError(f"A2Params.max_a1 must be >= 1, got {self.max_a1}")
        if not self.max_a0 >= 1:
            raise ValueError(f"A2Params.max_a0 must be >= 1, got {self.max_a0}")
        if not self.fail_reward <= 0:
            raise ValueError(f"A2Params.fail_reward must be <= 0, got {self.fail_reward}")


@dataclass(frozen=True)
class A2Option:
    """One A2 action."""

    kind: str
    """``GATEWAY``, ``SEGMENT`` or ``A1_ACTION``."""
    element: int
    """The place (GATEWAY), the path segment (SEGMENT); -1 for A1_ACTION."""
    target: Node
    """The gateway it drives to (``END``: the goal); for A1_ACTION the action i."""
    start: Node = -1
    """SEGMENT: the segment's start gateway."""
    members: tuple[int, ...] = ()
    """SEGMENT: the path segments it drives along (one, or a direction option's several)."""
    targets: tuple[Node, ...] = ()
    """SEGMENT: the end gateways that count as reached (``END``: the goal)."""

    @property
    def to_goal(self) -> bool:
        """Its target is the navigation goal (a path segment that ends in ``END``)."""
        return self.target == END or END in self.targets

    @property
    def name(self) -> str:
        if self.kind == GATEWAY:
            return f"place {self.element} -> gateway {node_name(self.target)}"
        if self.kind == SEGMENT:
            ends = ", ".join(
                "goal" if t == END else f"gateway {node_name(t)}" for t in self.targets
            )
            if len(self.members) > 1:
                return f"from gateway {node_name(self.start)} along {self.element} -> {ends}"
            return f"path {self.members[0]} -> {ends}"
        return f"A1 action {self.target}"


@dataclass
class A2Outcome:
    """What one A2 option did."""

    option: A2Option
    status: str
    a1_actions: int
    rewards: list[float]
    """Every primitive step's reward (tau = len)."""
    a1_starts: list[int] = field(default_factory=list)
    """Primitive steps into the option where each A1 action began."""

    @property
    def steps(self) -> int:
        return len(self.rewards)


@dataclass
class A2Episode(Episode):
    """An A2 episode: ``decisions`` counts A2 actions, ``a1_decisions`` the A1 ones."""

    a1_decisions: int = 0
    primitive: list[RecordedDecision] | None = None
    """``episode_steps(primitive=True)``: every primitive step as a one-step decision (its
    state, A0 action, reward and next state), the seed of options over A0."""


class A2Agent:
    """Navigation over A2 options on top of an A1 ``NavigationAgent`` (module docstring).

    Args:
        nav: the A1 (or A1-oracle, TF) agent whose world, percept and options are used; its
            own navigation learner is not used.
        abstraction: places, paths and gateways (``places.build_abstraction``); every unit of
            ``nav``'s features is given an element here.
        seed: seeds the A2 learners.
    """

    def __init__(
        self,
        nav: NavigationAgent,
        abstraction: Abstraction,
        seed: int,
        params: A2Params | None = None,
    ) -> None:
        if nav.actions is None:
            raise ValueError("A2 options run over A1 actions: give an A1, A1-oracle or TF agent")
        self.nav = nav
        self.params = params if params is not None else A2Params()
        self.abstraction = abstraction
        abstraction.assign_units(nav.percept.W, nav.percept.ids)
        self.seed = int(seed)
        ab = abstraction
        opts = [A2Option(GATEWAY, q.id, g) for q in ab.places for g in q.exits]
        if self.params.path_options == "segment":
            opts += [A2Option(SEGMENT, p.id, p.end, p.start, (p.id,), (p.end,)) for p in ab.paths]
        else:  # one per (start gateway, progress vector); element = the progress vector
            groups: dict[tuple[int, int], list[Any]] = {}
            for p in ab.paths:
                groups.setdefault((p.start, p.action), []).append(p)
            for (g0, i), ps in groups.items():
                ends = tuple(dict.fromkeys(p.end for p in ps))
                opts.append(A2Option(SEGMENT, i, ends[0], g0, tuple(p.id for p in ps), ends))
        self.n_a1 = len(nav.actions)
        self.n_a0 = len(A0)
        opts += [A2Option(A1_ACTION, -1, i) for i in range(self.n_a1)]
        self.options = opts
        self.index = {o: k for k, o in enumerate(opts)}
        self._available = {v: self._options_at(v) for v in ab.all_nodes(nav.percept.ids.tolist())}
        self.n_labels = max(len(v) for v in self._available.values())
        sp = self.params.nav.sarsa_params()
        self.learner = SarsaLambda(self.n_labels, sp, seed=learner_seed(self.seed, 10))
        self.option_learners = self._fresh_option_learners()
        self.clock = 0
        """Primitive steps over all episodes (the epsilon clock of every A2 learner)."""
        self.outcomes: Counter[tuple[str, str]] = Counter()
        """(option kind, how it ended) of every option run in learning episodes."""
        self.episodes = 0
        self._recording: list[RecordedDecision] | None = None
        """The primitive steps of the episode in progress, when they are recorded."""

    def _fresh_option_learners(self) -> dict[A2Option, SarsaLambda]:
        """A learner per gateway and path option, over the A1 or the A0 actions."""
        over_a0 = self.params.option_level == "A0"
        n, stream = (self.n_a0, 12) if over_a0 else (self.n_a1, 11)
        sp = self.params.nav.sarsa_params()
        return {
            o: SarsaLambda(n, sp, seed=learner_seed(self.seed, stream, k))
            for k, o in enumerate(self.options)
            if o.kind != A1_ACTION
        }

    # -- the options ------------------------------------------------------------------

    def node(self, state: Sequence[int]) -> Node:
        """``node(s)``: the distinctive state the abstraction names ``state`` by."""
        return self.abstraction.node(state)

    def in_initiation(self, o: A2Option, node: Node) -> bool:
        el = self.abstraction.element_of[node]
        if o.kind == GATEWAY:
            return el == (PLACE, o.element) and node != o.target
        if o.kind == SEGMENT:
            return node == o.start or (el[0] == PATH and el[1] in o.members)
        return True

    def _options_at(self, node: Node) -> list[A2Option]:
        here = [o for o in self.options if o.kind != A1_ACTION and self.in_initiation(o, node)]
        if here and not self.params.a1_actions:
            return here
        return here + [o for o in self.options if o.kind == A1_ACTION]

    def available(self, node: Node) -> list[A2Option]:
        """``O(s)``: the options that can start in a state of this node."""
        return self._available[node]

    def option_of(self, state: tuple[int, ...], label: int) -> A2Option:
        """The option label ``label`` names in ``state`` (``O(s)[label mod |O(s)|]``)."""
        avail = self.available(self.node(state))
        return avail[int(label) % len(avail)]

    def _select(self, learner: SarsaLambda, s: tuple[int, ...], greedy: bool = False) -> int:
        learner.steps = self.clock
        return learner.select(s, greedy=greedy, advance_clock=False)

    def _status(
        self, o: A2Option, reached: bool, cut: bool, w1: Node, w2: Node, n: int
    ) -> str | None:
        """How option ``o`` ends after its ``n``-th A1 action went from node ``w1`` to
        ``w2`` (None: it goes on): the goal, the step budget, the target, leaving ``I``, the
        cap, in this order (module docstring; a loop's start gateway is reached only from
        elsewhere). The one rule for running options and for the recorded experience that
        seeds them (``bootstrap``)."""
        if reached:
            return GOAL
        if cut:
            return BUDGET
        if o.kind == A1_ACTION:
            return DONE
        loop_start = o.kind == SEGMENT and w1 == w2 == o.start
        if not loop_start and (w2 == o.target or (o.kind == SEGMENT and w2 in o.targets)):
            return REACHED
        if not self.in_initiation(o, w2):
            return LEFT
        p = self.params
        if n >= (p.max_a0 if p.option_level == "A0" else p.max_a1):
            return CAP
        return None

    def _a1_steps(
        self, a: int, watch: GoalWatch, learn: bool
    ) -> Generator[Any, None, tuple[list[float], tuple[int, ...]]]:
        """A1 action ``a`` (``nav.act_steps``); returns its primitive rewards and the next
        state. While recording (``_recording``), each of its primitive steps is kept too, as a
        one-step decision: state, A0 action (``nav.primitive_of``), reward, next state (None
        where the goal or the time-out ended the episode)."""
        nav = self.nav
        steps = nav.act_steps(a, watch, learn=learn)
        rec = self._recording
        if rec is None:
            d = yield from steps
            return d.rewards, d.next_state
        s = nav.state()
        try:
            while True:
                try:
                    res = next(steps)
                except StopIteration as stop:
                    d = stop.value
                    return d.rewards, d.next_state
                yield res
                s2 = nav.state()
                end = watch.reached or watch.n_steps >= nav.task.max_steps
                u = nav.primitive_of(watch.command)
                rec.append(
                    RecordedDecision(s, u, [watch.rewards[-1]], None if end else s2, watch.reached)
                )
                s = s2
        finally:
            steps.close()

    def _a0_step(
        self, a: int, watch: GoalWatch
    ) -> Generator[Any, None, tuple[list[float], tuple[int, ...]]]:
        """Primitive action ``a`` (``nav.primitive_steps``); returns its reward and the next
        state, as ``_a1_steps`` does for an A1 action."""
        yield from self.nav.primitive_steps(a, watch)
        return list(watch.rewards), self.nav.state()

    def option_steps(
        self, o: A2Option, watch: GoalWatch, *, learn: bool = True
    ) -> Generator[Any, None, A2Outcome]:
        """Run option ``o`` from the current state over A1 actions, or over A0 ones
        (``A2Params.option_level``; module docstring), one primitive step per ``next()``;
        adds its steps to ``clock``."""
        nav, p = self.nav, self.params
        gamma = p.nav.gamma
        rewards: list[float] = []
        starts: list[int] = []
        if o.kind == A1_ACTION:
            starts.append(0)
            step_rewards, _ = yield from self._a1_steps(o.target, watch, learn)
            self.clock += len(step_rewards)
            return A2Outcome(o, GOAL if watch.reached else DONE, 1, list(step_rewards), starts)
        over_a0 = p.option_level == "A0"
        L = self.option_learners[o]
        L.start_episode()
        s = nav.state()
        w = self.node(s)
        a = self._select(L, s)
        n = 0
        while True:
            if over_a0:
                step_rewards, s2 = yield from self._a0_step(a, watch)
            else:
                starts.append(len(rewards))
                step_rewards, s2 = yield from self._a1_steps(a, watch, learn)
            n += 1
            rewards.extend(step_rewards)
            self.clock += len(step_rewards)
            rho, discount = smdp_return(step_rewards, gamma)
            w2 = self.node(s2)
            status = self._status(o, watch.reached, watch.cut, w, w2, n)
            if status is None:
                a2 = self._select(L, s2)
                if learn:
                    L.update(s, a, rho, s2, a2, discount=discount)
                s, a, w = s2, a2, w2
                continue
            if not learn or status == BUDGET:
                break
            if status == GOAL:
                if o.to_goal:
                    L.update(s, a, rho, s2, None)
            elif status == CAP:
                L.update(s, a, rho, s2, self._select(L, s2, greedy=True), discount=discount)
            else:  # reached, or left (the penalty)
                L.update(s, a, rho + (p.fail_reward if status == LEFT else 0.0), s2, None)
            break
        return A2Outcome(o, status, 0 if over_a0 else n, rewards, starts)

    # -- the bootstrap ----------------------------------------------------------------

    def bootstrap(
        self, traces: Sequence[EpisodeTrace], successful: Sequence[bool] | None = None
    ) -> dict[str, int]:
        """Seed every option's table and the A2 navigation learner from recorded A1
        episodes of this task (module docstring, "Bootstrap"); ``successful`` flags each
        trace (default: all reached the goal). Returns the samples each part was seeded
        from (``option_samples``: recorded A1 actions inside an option's initiation set,
        summed over options; ``executions``: option executions)."""
        if self.params.option_level != "A1":
            raise ValueError("bootstrap seeds options over A1 from A1 episodes; these are over A0")
        flags = [True] * len(traces) if successful is None else [bool(v) for v in successful]
        if len(flags) != len(traces):
            raise ValueError(f"{len(traces)} traces but {len(flags)} success flags")
        episodes = [self.nav.recorded_decisions(tr, ok) for tr, ok in zip(traces, flags)]
        gamma = self.params.nav.gamma
        fail = self.params.fail_reward
        nodes = [[self.node(d.state) for d in ds] for ds in episodes]  # once, not per option
        n_samples = self._seed_options(episodes, nodes)
        executions = []
        for ds, ns in zip(episodes, nodes):
            for k, d in enumerate(ds):
                avail = self.available(ns[k])
                for idx, o in enumerate(avail):
                    if o.kind == A1_ACTION and d.action != o.target:
                        continue
                    last, status = self._ends(o, ds, ns, k, consistent=True)
                    if status is None:  # the seeded option would have chosen otherwise
                        continue
                    if status == BUDGET or (
                        status == GOAL and o.kind != A1_ACTION and not o.to_goal
                    ):
                        # cut by the time-out, or by the goal on the way to another target:
                        # the option, seeded and running, would not have gone there
                        continue
                    rewards = [r for x in ds[k : last + 1] for r in x.rewards]
                    rho, discount = smdp_return(rewards, gamma)
                    labels = tuple(range(idx, self.n_labels, len(avail)))
                    executions.append((d.state, labels, rho, discount, ds[last].next_state))
        self.learner = _seed(self.learner, executions, fail)
        # The seeded tables hold the A1 agent's experience: their exploration schedule goes
        # on from its clock (epsilon 0.01 at E6.1's 1000 episodes), not from a novice's 0.1.
        self.clock = max(self.clock, self.nav.clock)
        return {"option_samples": n_samples, "executions": len(executions)}

    def _seed_options(
        self, episodes: Sequence[Sequence[RecordedDecision]], nodes: Sequence[Sequence[Node]]
    ) -> int:
        """Seed every option's table (``_seed``) from recorded decisions at its own level (A1
        actions, or primitive steps), each in its initiation set a sample of its semi-MDP
        (module docstring, "Bootstrap"); ``nodes[e][k]`` names decision ``k``'s state. Returns
        the samples, summed over options."""
        gamma = self.params.nav.gamma
        fail = self.params.fail_reward
        n_samples = 0
        for o, learner in self.option_learners.items():
            samples = []
            for ds, ns in zip(episodes, nodes):
                for d, v in zip(ds, ns):
                    if not self.in_initiation(o, v):
                        continue
                    status = self._recorded_status(o, d, v, 1)
                    if status == BUDGET or (status == GOAL and not o.to_goal):
                        continue  # cut: no backup, as when running
                    rho, discount = smdp_return(d.rewards, gamma)
                    if status in (None, CAP):
                        samples.append((d.state, (d.action,), rho, discount, d.next_state))
                    else:
                        penalty = fail if status == LEFT else 0.0
                        samples.append((d.state, (d.action,), rho + penalty, 1.0, None))
            n_samples += len(samples)
            self.option_learners[o] = _seed(learner, samples, fail)
        return n_samples

    def relearn_options_over_a0(self, episodes: Sequence[Sequence[RecordedDecision]]) -> int:
        """Sec. 7.2.2's last paragraph: replace every gateway and path option's policy over
        A1 by a new one over the primitive actions, bootstrapped from ``episodes``, the
        primitive steps of this agent's own A1-level options (``A2Episode.primitive``,
        recorded with ``run_episode(primitive=True)``), each seeded as ``bootstrap`` seeds
        the A1-level tables (``_seed``). The A2 navigation learner, the abstraction and the
        clock go on as they were (module docstring, "Options over A0"). Returns the samples
        seeded from."""
        if self.params.option_level == "A0":
            raise ValueError("the options are over A0 already")
        self.params = replace(self.params, option_level="A0")
        self.option_learners = self._fresh_option_learners()
        nodes = [[self.node(d.state) for d in ds] for ds in episodes]
        return self._seed_options(episodes, nodes)

    def _ends(
        self,
        o: A2Option,
        ds: Sequence[RecordedDecision],
        ns: Sequence[Node],
        k: int,
        *,
        consistent: bool = False,
    ) -> tuple[int, str | None]:
        """Where option ``o`` started at recorded decision ``k`` would have ended had it
        chosen the recorded A1 actions: the index of its last decision, and how (``_status``;
        ``ns[j]`` names decision ``j``'s state).
        ``consistent``: only if its policy, greedy on its table, would have chosen each of
        them (else status None): intra-option learning's condition."""
        learner = self.option_learners.get(o)
        for j in range(k, len(ds)):
            d = ds[j]
            if consistent and learner is not None:
                q = learner.q(d.state)
                if q[d.action] < q.max():
                    return j, None
            status = self._recorded_status(o, d, ns[j], j - k + 1)
            if status is not None:
                return j, status
        raise AssertionError("a recorded episode ends in a decision without a next state")

    def _recorded_status(self, o: A2Option, d: RecordedDecision, w1: Node, n: int) -> str | None:
        """``_status`` of option ``o`` after recorded decision ``d`` (from node ``w1``), its
        ``n``-th A1 action (the last decision, without a next state, was cut by the goal or
        the time-out)."""
        s2 = d.next_state
        cut = s2 is None and not d.reached
        return self._status(o, d.reached, cut, w1, END if s2 is None else self.node(s2), n)

    # -- episodes ---------------------------------------------------------------------

    def run_episode(self, record: bool = False, *, primitive: bool = False) -> A2Episode:
        """One learning episode from the start pose (``episode_steps``)."""
        return drive(self.episode_steps(record, primitive=primitive))

    def episode_steps(
        self, record: bool = False, *, primitive: bool = False
    ) -> Generator[Any, None, A2Episode]:
        """One learning episode as a stepper (one primitive step per ``next()``): A2 options
        chosen by the A2 navigation learner, each one SMDP step. ``primitive``: the episode's
        primitive steps under A1 actions are returned too (``A2Episode.primitive``); nothing
        the agent learns depends on it."""
        self._recording = [] if primitive else None
        try:
            ep = yield from self._episode(record)
        finally:
            ep_primitive, self._recording = self._recording, None
        ep.primitive = ep_primitive
        return ep

    def _episode(self, record: bool) -> Generator[Any, None, A2Episode]:
        nav, task = self.nav, self.nav.task
        gamma = self.params.nav.gamma
        nav.world.reset(np.array([task.start]))
        sarsa = self.learner
        sarsa.start_episode()
        watch = GoalWatch(nav.world, task, task.max_steps, record)
        log = DecisionLog()
        s = nav.state()
        a = self._select(sarsa, s)
        decisions = a1 = 0
        total = 0.0
        while True:
            o = self.option_of(s, a)
            log.add(watch.n_steps, s[-1], self.index[o])
            out = yield from self.option_steps(o, watch, learn=True)
            self.outcomes[(o.kind, out.status)] += 1
            decisions += 1
            a1 += out.a1_actions
            total += sum(out.rewards)
            rho, discount = smdp_return(out.rewards, gamma)
            s2 = nav.state()
            if watch.reached:
                sarsa.update(s, a, rho, s2, None)
                break
            if watch.n_steps >= task.max_steps:  # time-out: a truncation
                sarsa.update(s, a, rho, s2, self._select(sarsa, s2, True), discount=discount)
                break
            a2 = self._select(sarsa, s2)
            sarsa.update(s, a, rho, s2, a2, discount=discount)
            s, a = s2, a2
        self.episodes += 1
        trace = log.trace(watch)
        return A2Episode(watch.n_steps, decisions, total, watch.reached, watch.n_stalls, trace, a1)

    # -- checkpoints ------------------------------------------------------------------

    def save(self, folder: str | Path) -> Path:
        """Write the A2 agent so that ``restore`` into a fresh one (same abstraction, seed
        and A1 agent's arguments) goes on exactly: the A1 agent (``NavigationAgent.save``:
        its options go on learning under A2), the A2 navigation learner, every option's
        learner, the clock. Written to ``FOLDER.tmp`` first, then moved into place."""
        with staged_folder(folder) as tmp:
            self._write(tmp)
        return Path(folder)

    def _write(self, tmp: Path) -> None:
        self.nav.save(tmp / "a1")
        self.learner.save(tmp / "a2_navigation")
        (tmp / "a2_options").mkdir()
        for o, learner in self.option_learners.items():
            learner.save(tmp / "a2_options" / f"o{self.index[o]}")
        doc = {
            "format": "soda-a2-agent",
            "format_version": 1,
            "seed": self.seed,
            "clock": self.clock,
            "episodes": self.episodes,
            "options": [o.name for o in self.options],
            "option_level": self.params.option_level,
            "a1_actions": self.params.a1_actions,
        }
        (tmp / "a2.json").write_text(json.dumps(doc) + "\n")

    def restore(self, folder: str | Path) -> None:
        """Load what ``save`` wrote; ValueError when it is another agent's."""
        folder = Path(folder)
        doc = json.loads((folder / "a2.json").read_text())
        if doc.get("format") != "soda-a2-agent" or doc["seed"] != self.seed:
            raise ValueError(f"{folder}: not a checkpoint of this A2 agent (seed {self.seed})")
        if doc["options"] != [o.name for o in self.options]:
            raise ValueError(f"{folder}: its A2 options differ from this abstraction's")
        level = doc.get("option_level", "A1")
        if level != self.params.option_level:
            raise ValueError(
                f"{folder}: its options are over {level}, this agent's over "
                f"{self.params.option_level}"
            )
        saved = bool(doc.get("a1_actions", False))
        if saved != self.params.a1_actions:
            raise ValueError(
                f"{folder}: saved with a1_actions={saved}, this agent has a1_actions="
                f"{self.params.a1_actions} (the A1 actions beside the options)"
            )
        self.nav.restore(folder / "a1")
        self.learner = SarsaLambda.load(folder / "a2_navigation")
        for o in self.option_learners:
            self.option_learners[o] = SarsaLambda.load(folder / "a2_options" / f"o{self.index[o]}")
        self.clock, self.episodes = int(doc["clock"]), int(doc["episodes"])

    # -- one action at a time (the lab) -----------------------------------------------

    def decide(self, *, greedy: bool = True) -> A2Option:
        """The A2 learner's option in the current state (greedy by default)."""
        s = self.nav.state()
        return self.option_of(s, self._select(self.learner, s, greedy=greedy))

    def act(
        self, o: A2Option, *, learn: bool = False, budget: int | None = None, record: bool = False
    ) -> tuple[A2Outcome, GoalWatch]:
        """Run option ``o`` from the current state to its end or the goal (under ``budget``
        primitive steps, default the time-out); returns what it did and the watch. Its
        ``option.target`` is the gateway it drove to, ``a1_actions`` and ``steps`` the A1 and
        primitive steps it took."""
        task = self.nav.task
        watch = GoalWatch(self.nav.world, task, budget or task.max_steps, record)
        return drive(self.option_steps(o, watch, learn=learn)), watch


def saved_option_level(folder: str | Path) -> str:
    """The level (``OPTION_LEVELS``) the options of the A2 agent saved in ``folder`` act
    at, so that the agent restoring it is built at that level (``A2Agent.restore`` refuses
    another)."""
    doc = json.loads((Path(folder) / "a2.json").read_text())
    level = doc.get("option_level", "A1")
    if level not in OPTION_LEVELS:
        raise ValueError(f"{folder}: unknown option level {level!r}")
    return level


def _seed(
    learner: SarsaLambda,
    samples: Sequence[tuple[Any, tuple[int, ...], float, float, Any]],
    fail: float,
) -> SarsaLambda:
    """``learner`` (fresh) seeded with the certainty-equivalent values of recorded samples
    ``(s, actions, rho, discount, s')`` (``s' = None``: terminal): the ``Q`` of the
    empirical semi-MDP,

        Q(s, a) = mean over the samples of (s, a) of  rho + discount * max_b Q(s', b)

    (the max over the actions with samples in ``s'``; 0 at a terminal), by value iteration
    from 0 until no value moves by 1e-9. A sample names every action (label) it stands for.
    Samples into a state from which no sample reaches a terminal are left out first (their
    value is unbounded below). Actions without samples in a seeded state, and every action
    of a state first met later (the returned learner's ``q_init``), are set below all values
    of the samples, by ``fail`` (module docstring). Without samples, ``learner`` itself.
    """
    if not samples:
        return learner
    states = list(dict.fromkeys(x[0] for x in samples))
    index = {st: i for i, st in enumerate(states)}
    n_s, n_a = len(states), learner.n_actions
    src = np.array([index[x[0]] for x in samples], np.int64)
    nxt = np.array([n_s if x[4] is None else index.get(x[4], -1) for x in samples], np.int64)
    # the states from which a sample chain reaches a terminal (n_s: the terminal itself)
    good = np.zeros(n_s + 1, bool)
    good[n_s] = True
    while True:
        ok = (nxt >= 0) & good[nxt]
        new = good.copy()
        new[src[ok]] = True
        if np.array_equal(new, good):
            break
        good = new
    keep = np.flatnonzero(ok)
    if keep.size == 0:
        return learner
    groups: dict[tuple[int, tuple[int, ...]], int] = {}
    gid = np.array(
        [groups.setdefault((src[i], samples[i][1]), len(groups)) for i in keep], np.int64
    )
    g_state = np.zeros(len(groups), np.int64)
    for (si, _), g in groups.items():
        g_state[g] = si
    rho = np.array([samples[i][2] for i in keep])
    disc = np.array([samples[i][3] for i in keep])
    to = nxt[keep]
    count = np.bincount(gid, minlength=len(groups))
    q = np.zeros(len(groups))
    for _ in range(100_000):
        v = np.full(n_s + 1, -np.inf)
        np.maximum.at(v, g_state, q)
        v[n_s] = 0.0
        new = np.bincount(gid, rho + disc * v[to], minlength=len(groups)) / count
        done = np.max(np.abs(new - q)) < 1e-9
        q = new
        if done:
            break
    rows: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    for (si, labels), g in groups.items():
        vals, seen = rows.setdefault(si, (np.zeros(n_a), np.zeros(n_a, bool)))
        vals[list(labels)] = q[g]
        seen[list(labels)] = True
    floor = float(q.min()) + fail
    seeded = SarsaLambda(n_a, replace(learner.params, q_init=floor), seed=learner.seed)
    for si, (vals, seen) in rows.items():
        seeded.set_q(states[si], np.where(seen, vals, floor))
    return seeded
