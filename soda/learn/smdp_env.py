"""SODA's abstraction as a Gymnasium environment: one high-level action per ``step`` (an SMDP).

The primitive environment (``soda.sim.env.SodaNavEnv``) exposes the robot's raw sensors and
A0. This one exposes what SODA learns on top (Sec. 3.1): the state is the *distinctive
state* the robot is in, the winner of the current scan over a learned feature set (with
the stall bit and the compass, Sec. 6.1; and the 10 m position bins in ACES, Sec. 6.3), and
an action is a whole high-level action of A1 (Sec. 3.1 step 5): TF_ij (trajectory-following
along a_i until the winner j changes, Sec. 3.3) then HC_k (hill-climbing to the new
winner's local maximum, Sec. 3.4), or TF_ij alone (``condition="TF"``, the ablation of Sec.
6.2). Any agent (DQN, PPO, tabular) can then navigate over distinctive states, as the
thesis's Sarsa(lambda) agent does; the actions are run by the one option engine
(``soda.learn.navigation.NavigationAgent.act_steps`` over ``soda.learn.high_level``).

What a step means (SMDP semantics, eq. 2.9-2.10, Sec. 2.2):

    one ``step(i)`` = one decision: option i runs tau >= 1 primitive steps, until it ends,
                      the goal is reached (the option is cut off at once) or the episode's
                      primitive budget ``max_steps`` runs out
    reward          = rho = sum_{t=0}^{tau-1} gamma^t r_{t+1}   (the primitive rewards of
                      Sec. 6.1, 0 / -1 / -6, discounted *inside* the option by ``gamma``)
    info["tau"]     = tau;  info["discount"] = gamma^tau;  info["rewards"] = [r_1, ..., r_tau]

A learner over this env should bootstrap with ``gamma^tau``, not a fixed per-step gamma:
``Q(s,a) += alpha [rho + gamma^tau max_a' Q(s',a') - Q(s,a)]``. With the thesis's
``gamma = 1`` (the default) rho is the plain sum and the return of an episode is minus its
length in primitive steps, less 5 per stall, exactly as in the primitive env; an agent with
a fixed discount per ``step`` (SB3's DQN and PPO) sees a discount per decision instead,
which is a different (but common) objective. The time-out counts primitive steps
(``info["primitive_steps"]``), so episodes of both envs are comparable step for step.

The options (Sec. 5.1-5.2) start untrained and learn while the env runs (``learn=True``,
each option with its own Sarsa(lambda), as in the thesis's navigation runs), or are loaded
from a run's checkpoint (``options=PATH``: a ``NavigationAgent.save`` folder, e.g. a
navigation run's ``agent/``) and, with ``learn=False``, frozen. The feature set is a saved
GNG (``gng=PATH``) or, by default, the thesis's exploration (500,000 steps of a uniformly
random A0 walk, seed 0, Sec. 4.2) trained on first use and cached under
``$XDG_CACHE_HOME/soda-lab/gng/`` (``default_gng``): offline, the same network every time.

Because the options learn, an episode is not replayed by the same ``reset(seed=)`` once
options have changed: the ids are registered ``nondeterministic`` when ``learn=True``.
``reset(seed=s)`` still fixes the world's noise (the first observation is bit-exact).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any, ClassVar, Literal

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from soda.learn.gng import HomeostaticGNG
from soda.learn.navigation import CONDITION_A0, CONDITIONS, GoalWatch, NavigationAgent
from soda.learn.options import drive
from soda.learn.sarsa import smdp_return
from soda.sim.env import (
    SodaNavEnv,
    _grid_of,
    _render_background,
    _render_frame,
    _retask,
    goal_distance,
    resolve_task,
)
from soda.sim.grid import OccupancyGrid

DEFAULT_GNG_STEPS = 500_000
"""Sec. 4.2: the exploration that trains the default feature set (500,000 A0 steps)."""
DEFAULT_GNG_SEED = 0
"""Seed of the default exploration (walk and noise)."""


def gng_cache_dir() -> Path:
    """Where ``default_gng`` keeps the networks it trained: ``$SODA_GNG_CACHE``, else
    ``$XDG_CACHE_HOME/soda-lab/gng`` (``~/.cache/soda-lab/gng``)."""
    env = os.environ.get("SODA_GNG_CACHE")
    if env:
        return Path(env)
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return base / "soda-lab" / "gng"


def default_gng(
    map_name: str, steps: int = DEFAULT_GNG_STEPS, seed: int = DEFAULT_GNG_SEED
) -> Path:
    """The ``.npz`` of the thesis's GNG for a built-in map: trained on first use by
    ``soda.experiments.e5_common.provide_gng`` (a random A0 walk of ``steps`` steps from the
    map's first start, ``seed``, thesis parameters) and cached in ``gng_cache_dir()``;
    later calls (any process) load the cached network."""
    from soda.experiments.e5_common import provide_gng

    folder = gng_cache_dir() / f"{map_name}-seed{int(seed)}-steps{int(steps)}"
    npz, _ = provide_gng(folder, steps=int(steps), seed=int(seed), map_name=map_name)
    return npz


class SodaOptionEnv(gym.Env[dict[str, Any], int]):
    """
    The navigation task of Ch. 6 over SODA's high-level actions: one ``step`` is one A1
    (or TF) action, several primitive steps long (see the module docstring for the SMDP
    semantics).

    ## Action Space

    ``Discrete(4)``: action i is TF_ij then HC_k (A1), or TF_ij alone (TF), where j is the
    current winner and a_i the i-th row of A0 (0 forward, 1 backward, 2 left, 3 right):
    ``|A1| = |A0|`` in every state (Sec. 3.1 step 5).

    ## Observation Space

    | Key       | Space                   | Meaning                                                        |
    |-----------|-------------------------|----------------------------------------------------------------|
    | `winner`  | Discrete(U)             | row of the winning unit (of U) for the current scan: the distinctive state (Sec. 3.2) |
    | `stall`   | Discrete(2)             | 1 when the action's last primitive step was blocked (Sec. 6.1)  |
    | `compass` | Discrete(8)             | heading sector of 45 deg, 0 = east, counter-clockwise (Sec. 6.1) |
    | `xy_bin`  | MultiDiscrete([nx, ny]) | only with ``xy_bin`` set (ACES: 10 m bins, Sec. 6.3)           |
    | `top_n`   | MultiDiscrete([U] * n)  | only with ``top_n = n > 1``: the n best-matching rows, best first (Sec. 3.3's Top-n) |

    A row indexes the feature set's ``percept.ids`` (``info["winner_id"]`` is the GNG's
    stable unit id). For an MLP policy, ``gymnasium.wrappers.FlattenObservation`` one-hot
    codes the whole dict into one Box.

    ## Rewards, episode end

    ``reward`` is the option's discounted primitive return rho (Sec. 6.1 rewards; eq. 2.9).
    Terminated: the robot centre came within ``goal_radius`` of the goal during the action
    (it was cut off there). Truncated: ``max_steps`` *primitive* steps have passed.
    ``info``: ``tau``, ``discount`` (gamma^tau), ``rewards``, ``primitive_steps`` (this
    episode), ``is_success``, ``winner_id``, ``pose``, ``distance_to_goal``, ``option``
    (the last option's key, ``("tf", i, j)`` or ``("hc", k)``).

    ## Arguments

    ``map``, ``start``, ``goal``, ``goal_radius``, ``max_steps``, ``xy_bin`` as
    ``SodaNavEnv``; ``condition`` ``"A1"`` (default), ``"TF"`` or ``"A1-oracle"``;
    ``gng`` a saved GNG path (default ``default_gng(map)``); ``options`` a checkpoint folder
    whose learned options to load; ``learn`` whether the options keep learning (default
    True); ``gamma`` the discount inside an option (default 1.0, Sec. 6.1); ``top_n``;
    ``seed`` the options' and the world's seeds before the first seeded reset
    (``soda.learn.navigation.agent_seeds``); ``render_mode`` None or ``"rgb_array"``.
    ``reset(options={"start": ..., "goal": ...})`` changes the task (names or coordinates,
    as the arguments) from this episode on: goal-conditioned use.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
        map: str | Path | OccupancyGrid = "tmaze",
        condition: str = "A1",
        gng: str | Path | HomeostaticGNG | None = None,
        options: str | Path | None = None,
        learn: bool = True,
        gamma: float = 1.0,
        top_n: int = 1,
        start: str | Sequence[float] | None = None,
        goal: str | Sequence[float] | None = None,
        goal_radius: float | None = None,
        max_steps: int | None = None,
        xy_bin: float | Literal["map"] | None = "map",
        seed: int = 0,
        render_mode: str | None = None,
    ) -> None:
        if condition not in CONDITIONS or condition == CONDITION_A0:
            options_conditions = [c for c in CONDITIONS if c != CONDITION_A0]
            raise ValueError(
                f"condition must be one of {options_conditions} (for A0 use SodaNavEnv), "
                f"got {condition!r}"
            )
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        if not 0.0 <= float(gamma) <= 1.0:
            raise ValueError(f"gamma must be in [0, 1], got {gamma!r}")
        if int(top_n) < 1:
            raise ValueError(f"top_n must be at least 1, got {top_n!r}")
        self.render_mode = render_mode
        self.grid = _grid_of(map)
        if gng is None:
            if not isinstance(map, str):
                raise ValueError("gng=PATH is needed for a map that is not a built-in name")
            gng = default_gng(map)
        features = gng if isinstance(gng, HomeostaticGNG) else HomeostaticGNG.load(gng)
        self._task_args = {"goal_radius": goal_radius, "max_steps": max_steps, "xy_bin": xy_bin}
        task = resolve_task(self.grid, start=start, goal=goal, **self._task_args)
        self.agent = NavigationAgent(self.grid, task, features, condition, int(seed))
        if options is not None:
            if self.agent.restore_options(options) == 0:
                raise ValueError(f"{options}: the checkpoint holds no learned options")
        self.percept = self.agent.percept
        self.condition = condition
        self.learn = bool(learn)
        self.gamma = float(gamma)
        self.top_n = int(top_n)
        n_units = int(self.percept.ids.shape[0])
        assert self.agent.actions is not None
        self.action_space = spaces.Discrete(len(self.agent.actions))
        obs: dict[str, spaces.Space] = {
            "winner": spaces.Discrete(n_units),
            "stall": spaces.Discrete(2),
            "compass": spaces.Discrete(8),
        }
        if task.xy_bin is not None:
            obs["xy_bin"] = spaces.MultiDiscrete(np.array(task.xy_bin_counts, dtype=np.int64))
        if self.top_n > 1:
            obs["top_n"] = spaces.MultiDiscrete(np.full(min(self.top_n, n_units), n_units))
        self.observation_space = spaces.Dict(obs)
        self._watch: GoalWatch | None = None
        self._seeded = False
        self._background: tuple[np.ndarray, float] | None = None
        self._last_option: tuple[Any, ...] = ()

    @property
    def task(self) -> Any:
        """The current ``NavTask`` (start, goal, radius, time-out, bins)."""
        return self.agent.task

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, Any], dict[str, Any]]:
        super().reset(seed=seed)
        agent, world = self.agent, self.agent.world
        if options:
            agent.task = _retask(self.grid, self.task, options, world)
        if seed is not None or not self._seeded:
            if seed is not None:
                world.seed = int(seed)
            world.steps[:] = 0
            self._seeded = True
        world.reset(np.array([self.task.start]))
        self._watch = GoalWatch(world, self.task, self.task.max_steps, record=False)
        self._last_option = ()
        return self._obs(), self._info([], 1.0)

    def step(self, action: int) -> tuple[dict[str, Any], float, bool, bool, dict[str, Any]]:
        if self._watch is None:
            raise RuntimeError("call reset() before step()")
        a = int(action)
        if not 0 <= a < self.action_space.n:
            raise ValueError(f"action must be in 0..{self.action_space.n - 1}, got {action!r}")
        watch = self._watch
        decision = drive(self.agent.act_steps(a, watch, learn=self.learn))
        if self.agent.current is not None:
            self._last_option = self.agent.current.option
        rho, discount = smdp_return(decision.rewards, self.gamma)
        terminated = bool(watch.reached)
        truncated = not terminated and watch.n_steps >= self.task.max_steps
        return (
            self._obs(),
            float(rho),
            terminated,
            truncated,
            self._info(decision.rewards, discount),
        )

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array":
            return None
        if self._background is None:
            self._background = _render_background(self.grid)
        background, px = self._background
        world = self.agent.world
        return _render_frame(
            background, px, self.grid, self.task, world.poses[0], world.robot.radius
        )

    def _obs(self) -> dict[str, Any]:
        state = self.agent.state()  # (stall, compass, [x-bin, y-bin,] winner id)
        obs: dict[str, Any] = {
            "winner": np.int64(self.percept.row(state[-1])),
            "stall": np.int64(state[0]),
            "compass": np.int64(state[1]),
        }
        if self.task.xy_bin is not None:
            obs["xy_bin"] = np.array(state[2:4], dtype=np.int64)
        if self.top_n > 1:
            ids, _ = self.percept(self.agent.world.ranges[0], self.top_n, 0)
            obs["top_n"] = np.array([self.percept.row(u) for u in ids], dtype=np.int64)
        return obs

    def _info(self, rewards: list[float], discount: float) -> dict[str, Any]:
        world, watch = self.agent.world, self._watch
        pose = world.poses[0].copy()
        return {
            "tau": len(rewards),
            "discount": discount,
            "rewards": list(rewards),
            "primitive_steps": 0 if watch is None else watch.n_steps,
            "is_success": bool(watch is not None and watch.reached),
            "winner_id": int(self.percept.winner(world.ranges[0])),
            "pose": pose,
            "distance_to_goal": float(goal_distance(pose[:2], self.task.goal)),
            "option": self._last_option,
        }


__all__ = ["SodaNavEnv", "SodaOptionEnv", "default_gng", "gng_cache_dir"]
