"""The scene's side panel (viser's GUI): which run it shows, its controls, its progress,
its live curves and the view settings. Built once; its callbacks only enqueue.

``ScenePanel`` is driven by ``soda_lab.scene.scene.LabScene``'s writer thread: ``show_run``,
``show_status`` and ``show_curves`` assign only what changed; ``reset`` empties it for the
next run.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

SPEEDS = ("x1", "x10", "max")
"""Speed buttons; the label is the value passed to ``on_control(run_id, "speed", value)``
(the REST API's ``{"speed": "x1" | "x10" | "max"}``)."""

COMMANDS = ("pause", "resume", "step", "stop")
AXIS_PX = 64  # width of a curve's y-axis labels ("10,000" fits; the default clipped it)

CURVES: dict[str, tuple[str, str, str]] = {
    "episode_length": ("Episode length (steps)", "steps", "#1e78e6"),
    "reward": ("Reward per episode", "reward", "#e0601e"),
    "units": ("GNG units", "units", "#2a9d4b"),
    "quantisation_error": ("Quantisation error (relative)", "error", "#b03ab0"),
}
"""The live curves a snapshot may carry: key -> (title, series label, colour)."""

NO_RUN_TEXT = (
    "**No run is being watched.** Start a run on the lab page, or pick one in its run list: "
    "the robot, its laser and what it learns appear here."
)
LEGEND_TEXT = """
- **Blue disc**: the robot (red while stalled against a wall); white tick: its heading.
- **Orange fan**: the 180-beam laser scan, beam 0 on the robot's right.
- **Light-blue dots**: where the robot has been (the last 2000 positions).
- **Green dots**: the map's targets; **blue arrows**: its start poses.
- **Magenta diamonds**: the last 100 distinctive states reached.
- **Blue / orange line**: the current option's path (trajectory-following / hill-climbing).
- **Red polar plot** beside the robot: the prototype of the winning GNG unit, i.e. the
  perceptual feature that best matches the current scan.
- **Gallery** below a wide map (right of a tall one): every GNG prototype; yellow boxes
  mark the Top-n units, the red box the winner.
"""


def count_text(n: Any, noun: str) -> str:
    """'1 edge', '3 edges', '? edges' (an unknown count)."""
    if not isinstance(n, int | float):
        return f"? {noun}s"
    return f"{int(n):,} {noun}{'' if int(n) == 1 else 's'}"


def status_text(snap: dict[str, Any]) -> str:
    """The progress panel's markdown for one snapshot."""
    lines = [
        f"- steps: **{int(snap.get('steps') or 0):,}**",
        f"- episodes: **{int(snap.get('episodes') or 0):,}**",
    ]
    gng = snap.get("gng")
    if gng:
        err = gng.get("error")
        err_s = f"{float(err):.4f}" if isinstance(err, int | float) else "n/a"
        lines.append(
            f"- GNG: **{count_text(gng.get('units'), 'unit')}**, "
            f"{count_text(gng.get('edges'), 'edge')}, "
            f"error {err_s}"
        )
    if snap.get("winner") is not None:
        top = ", ".join(str(u) for u in (snap.get("top_n") or ())[:8])
        lines.append(f"- winner: unit **{snap['winner']}**; Top-n: {top or 'none'}")
    if snap.get("stall"):
        lines.append("- **stalled** against a wall")
    return "\n".join(lines)


class ScenePanel:
    """viser's side panel. ``on_command_click`` and ``on_speed_click`` (viser's click
    events of the Run and Speed buttons) and ``on_view()`` run in viser's threads: they must
    only enqueue."""

    def __init__(
        self,
        server: Any,
        on_command_click: Callable[[Any], Any],
        on_speed_click: Callable[[Any], Any],
        on_view: Callable[[], None],
    ) -> None:
        import viser.uplot  # lazily: the library and its tests never need it

        gui = server.gui
        gui.configure_theme(
            control_width="medium", dark_mode=False, show_logo=False, show_share_button=False
        )
        gui.main_panel.dock_right()  # beside the canvas, not over the gallery
        self.title = gui.add_markdown(NO_RUN_TEXT)
        with gui.add_folder("Run controls"):
            self.buttons = gui.add_button_group("Run", ("Pause", "Resume", "Step", "Stop"))
            self.speed = gui.add_button_group("Speed", SPEEDS)
            self.control_note = gui.add_markdown("")
        self.buttons.on_click(on_command_click)
        self.speed.on_click(on_speed_click)
        with gui.add_folder("Progress"):
            self.status = gui.add_markdown("")
        # Hidden until a run sends curves: empty plots only puzzle people. One plot per
        # kind of curve (CURVES), each shown only while the watched run sends it.
        self.curves = gui.add_folder("Learning curves", visible=False)
        self.plots: dict[str, Any] = {}
        with self.curves:
            empty = (np.zeros(0), np.zeros(0))
            for key, (title, label, colour) in CURVES.items():
                self.plots[key] = gui.add_uplot(
                    empty,
                    (
                        viser.uplot.Series(label="x"),
                        viser.uplot.Series(label=label, stroke=colour, width=2),
                    ),
                    title=title,
                    scales={
                        "x": viser.uplot.Scale(time=False, auto=True),
                        "y": viser.uplot.Scale(auto=True),
                    },
                    axes=(viser.uplot.Axis(), viser.uplot.Axis(size=AXIS_PX)),
                    aspect=2.0,
                    visible=False,
                )
        with gui.add_folder("View", expand_by_default=False):
            self.top_down = gui.add_checkbox(
                "Top-down 2-D view",
                True,
                hint="Keep the camera looking straight down (pan and zoom stay free); "
                "untick for a free 3-D orbit.",
            )
            self.reframe = gui.add_button("Fit the map")
        self.top_down.on_update(lambda _event: on_view())
        self.reframe.on_click(lambda _event: on_view())
        with gui.add_folder("What you see", expand_by_default=False):
            gui.add_markdown(LEGEND_TEXT)
        self._sig: dict[str, Any] = {}

    def show_run(self, snap: dict[str, Any] | None) -> None:
        if snap is None:
            self.title.content = NO_RUN_TEXT
            return
        self.title.content = (
            f"**Watching run `{snap.get('run_id')}`**: {snap.get('kind', '?')} on map "
            f"**{snap.get('map', '?')}**. The buttons below control this run, like the lab page."
        )

    def show_status(self, snap: dict[str, Any]) -> None:
        text = status_text(snap)
        if self._sig.get("status") != text:
            self.status.content = text
            self._sig["status"] = text

    def show_curves(self, curves: dict[str, Sequence[float]] | None) -> None:
        if not curves or not curves.get("x"):
            return
        xs = curves["x"]
        keys = [k for k in CURVES if curves.get(k)]
        sig = (len(xs), xs[-1], tuple((k, len(curves[k])) for k in keys))
        if sig == self._sig.get("curves"):
            return
        self._sig["curves"] = sig
        if not self.curves.visible:
            self.curves.visible = True
        x = np.asarray(xs, dtype=np.float64)
        for key, plot in self.plots.items():
            if key not in keys:
                if plot.visible:
                    plot.visible = False
                continue
            y = np.asarray([np.nan if v is None else v for v in curves[key]], dtype=np.float64)
            n = min(len(x), len(y))
            plot.data = (x[:n], y[:n])
            if not plot.visible:
                plot.visible = True

    def reset(self) -> None:
        """Empty the curves (and forget what was shown) for the next run."""
        self._sig.clear()
        self.curves.visible = False
        empty = (np.zeros(0), np.zeros(0))
        for plot in self.plots.values():
            plot.data = empty
            plot.visible = False
