"""E6.1 with overridden settings (docs/reproduction.md, issue 11).

    python docs/scripts/nav_variant.py OUT [scale=quick] [seed=0] [FIELD=VALUE ...] [hc.FIELD=VALUE ...]

``FIELD`` is a ``NavExperimentConfig`` field (``gng_steps=500000 agents=3 episodes=400
conditions=A0,A1 max_steps=5000``, ``routes=top_left-top_right,bottom-top_left``),
``hc.FIELD`` an ``HCParams`` field (``hc.stop_when_stalled=1``, ``hc.end_on_exit=1``,
``hc.stop=abs``). Runs the experiment with the E6 runner (resuming, as ``soda experiment
tmaze`` does) and prints each condition's summary row and the tests.
"""

from __future__ import annotations

import sys
import time
from dataclasses import fields, replace
from pathlib import Path

from soda.experiments import e6_1_tmaze as e61
from soda.experiments.e6_common import run_navigation_experiment
from soda.learn.hill_climbing import HCParams

COLUMNS = (
    "final_mean_steps",
    "final_sem_steps",
    "success_rate_last_100",
    "abstract_actions_per_success",
    "transition_entropy_bits",
    "transition_entropy_winner_bits",
    "end_spread_m",
    "tf_end_spread_m",
    "null_action_rate",
    "ping_pong_rate",
    "hc_winner_change_rate",
    "first_success_episode_median",
)


def _value(current: object, text: str) -> object:
    if isinstance(current, bool):
        return text in ("1", "true", "True")
    if isinstance(current, tuple):
        return tuple(text.split(","))
    if current is None or isinstance(current, int):
        return int(text)
    return type(current)(text)


def main(argv: list[str]) -> None:
    out = Path(argv[0])
    kw = dict(a.split("=", 1) for a in argv[1:])
    cfg = e61.SCALES[kw.pop("scale", "quick")]
    seed = int(kw.pop("seed", "0"))
    if "routes" in kw:
        routes = tuple(tuple(r.split("-", 1)) for r in kw.pop("routes").split(","))
        cfg = replace(cfg, routes=routes)
    hc_fields = {f.name: f for f in fields(HCParams)}
    hc = {}
    for key in [k for k in kw if k.startswith("hc.")]:
        name = key[3:]
        if name not in hc_fields:
            raise SystemExit(f"HCParams has no field {name!r}")
        hc[name] = _value(getattr(cfg.hc, name), kw.pop(key))
    if hc:
        cfg = replace(cfg, hc=replace(cfg.hc, **hc))
    for key, text in kw.items():
        cfg = replace(cfg, **{key: _value(getattr(cfg, key), text)})
    t0 = time.time()
    run = run_navigation_experiment(cfg, out, seed=seed, workers=2)
    print(f"wall {time.time() - t0:.0f} s")
    for row in run["summary"]:
        print(row["condition"], {k: row.get(k) for k in COLUMNS})
    print(run["tests"])


if __name__ == "__main__":
    main(sys.argv[1:])
