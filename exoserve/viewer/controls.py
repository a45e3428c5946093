"""The viewer's panel (viser's GUI): the status, the pose sliders [deg], the target's settings,
the bundles' bars and the replay's controls; what they show, and the target they set.

The panel only shows and reads values: planning and drawing are the viewer's
(:mod:`exoserve.viewer.app`). Units as labelled: degrees, N/m, metres, kPa.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
import viser

from exoserve.planning.targets import BandTarget, DirectionTarget, Target
from exoserve.viewer import view_model

ARMS = ("right", "left")
# Target kinds the panel can show (the controls make the first two; live mode shows any).
KINDS = ("band", "direction", "matrix", "min_stiffness")


class Controls:
    """The panel of one viewer.

    Args:
        gui: viser's GUI of the server.
        joint_names: the joints, in order; ``ranges_deg``: each joint's slider range [deg].
        arm: the arm shown first; ``q_deg``: its joint angles [deg].
        locked: the controls only show values (live mode and replays of a run), never set them.
    """

    # viser's handles are typed per kind; the panel treats them alike (value, on_update)
    sliders: list[Any]
    bars: list[Any]
    bar_captions: list[Any]

    def __init__(
        self,
        gui: viser.GuiApi,
        joint_names: list[str],
        ranges_deg: list[tuple[float, float]],
        arm: str,
        q_deg: np.ndarray,
        locked: bool,
    ) -> None:
        self.joint_names = joint_names
        gui.configure_theme(control_width="large")
        self.status_md = gui.add_markdown("")
        self.age_md = gui.add_markdown("")  # live mode: the plan's age
        with gui.add_folder("Pose"):
            self.arm_dd: Any = gui.add_dropdown("arm", ARMS, initial_value=arm)
            self.sliders = [
                gui.add_slider(name, min=lo, max=hi, step=0.5, initial_value=float(q))
                for name, (lo, hi), q in zip(joint_names, ranges_deg, q_deg, strict=True)
            ]
        with gui.add_folder("Target"):
            kinds = KINDS if locked else KINDS[:2]
            self.kind_dd: Any = gui.add_dropdown("kind", kinds, initial_value="band")
            self.stiffness_in: Any = gui.add_number("stiffness [N/m]", 100.0, min=1.0, max=5000.0, step=1.0)
            self.anchor_in: Any = gui.add_vector3("band anchor [m]", (0.35, -0.25, -0.75), step=0.01)
            self.rest_in: Any = gui.add_number(
                "rest length [m] (0: no pull)", 0.0, min=0.0, max=2.0, step=0.01
            )
            self.direction_in: Any = gui.add_vector3("direction", (1.0, 0.0, 0.0), step=0.1)
            self.objective_dd: Any = gui.add_dropdown(
                "objective", ("min_pressure", "smooth"), initial_value="min_pressure"
            )
            self.model_dd: Any = gui.add_dropdown("stiffness model", ("full", "joints"), initial_value="full")
            self.target_md = gui.add_markdown("")
        with gui.add_folder("Stiffness and pressures"):
            self.legend_md = gui.add_markdown("")
            # each bar under its caption: joint, muscle a or b, pressure [kPa]
            self.bar_captions, self.bars = [], []
            for name in joint_names:
                for side in ("a", "b"):
                    self.bar_captions.append(gui.add_markdown(f"{name}, muscle {side}"))
                    self.bars.append(gui.add_progress_bar(0.0))
            self.bars_md = gui.add_markdown("")
        self.replay_folder = gui.add_folder("Replay", visible=False)
        with self.replay_folder:
            self.play_cb: Any = gui.add_checkbox("play", False)
            self.step_sl: Any = gui.add_slider("step", min=0, max=1, step=1, initial_value=0)
        self.bar_items: list[view_model.Bar] = []
        self.lock(locked)

    @property
    def target_inputs(self) -> tuple[Any, ...]:
        """The controls that set the pose and the target."""
        return (
            *self.sliders,
            self.kind_dd,
            self.stiffness_in,
            self.anchor_in,
            self.rest_in,
            self.direction_in,
            self.objective_dd,
            self.model_dd,
        )

    def lock(self, locked: bool) -> None:
        """Disable (or enable) the pose and target controls."""
        for h in self.target_inputs:
            h.disabled = locked

    def on_change(
        self, controls: Callable[[], None], arm: Callable[[], None], step: Callable[[int], None]
    ) -> None:
        """Call ``controls`` when a pose or target control changes, ``arm`` when the arm does,
        ``step(i)`` when the replay's step slider moves."""
        for h in self.target_inputs:
            h.on_update(lambda _: controls())
        self.arm_dd.on_update(lambda _: arm())
        self.step_sl.on_update(lambda _: step(int(self.step_sl.value)))

    def target(self) -> Target:
        """The target set by the controls."""
        k = float(self.stiffness_in.value)
        if self.kind_dd.value == "direction":
            return DirectionTarget(np.array(self.direction_in.value, float), k)
        rest = float(self.rest_in.value)
        return BandTarget(np.array(self.anchor_in.value, float), k, rest if rest > 0 else None)

    def set_pose(self, q: np.ndarray) -> None:
        """The sliders at joint angles ``q`` [rad] (kept within their ranges)."""
        for slider, v in zip(self.sliders, np.degrees(np.asarray(q, float)), strict=True):
            slider.value = float(min(max(v, slider.min), slider.max))

    def follow(self, panel: view_model.Panel) -> None:
        """The (locked) controls at ``panel``'s values: the arm, the pose, the target."""
        self.arm_dd.value = panel.arm
        self.set_pose(np.radians(panel.q_deg))
        self.kind_dd.value = panel.kind
        if panel.stiffness is not None:
            self.stiffness_in.value = panel.stiffness
        if panel.anchor is not None:
            self.anchor_in.value = panel.anchor
        if panel.rest_length is not None:
            self.rest_in.value = panel.rest_length
        if panel.direction is not None:
            self.direction_in.value = panel.direction
        self.model_dd.value = panel.stiffness_model

    def show_bars(self, items: list[view_model.Bar]) -> None:
        """The bundles' bars (fractions of the supply range) and their captions and table."""
        for bar, caption, item in zip(self.bars, self.bar_captions, items, strict=True):
            bar.value = 100.0 * min(max(item.fraction, 0.0), 1.0)
            caption.content = item.caption
        self.bar_items = items
        self.bars_md.content = view_model.bars_text(items)


def slider_ranges(qmin: np.ndarray, qmax: np.ndarray) -> list[tuple[float, float]]:
    """Each joint's slider range [deg] from its actuation range [rad]."""
    return [(math.degrees(lo), math.degrees(hi)) for lo, hi in zip(qmin, qmax, strict=True)]
