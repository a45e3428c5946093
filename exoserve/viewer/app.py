"""The browser viewer (viser): both arms from the project's URDF (through yourdfpy), the hand,
the band to its anchor, the stiffness ellipsoid, the bundles' pressures and the plan's status.

Three uses:

* **interactive** (``exoserve view``): joint sliders within the actuation ranges and the target's
  settings; every change re-plans in-process (about 0.1 ms) and redraws;
* **replay** (``exoserve view --replay traj.json`` or ``--gymnastics``): a trajectory (the JSON
  body of ``/v1/plan/trajectory``) planned once, played at ``REPLAY_FPS`` steps a second, paused
  and scrubbed, its pressures plotted against the seconds from its start; ``--replay sim.csv``
  plays a file of ``exoserve simulate`` in its own time (:func:`load_simulation_file`: the
  simulated postures, each with the band's plan there);
* **live** (``exoserve serve --viewer``): the last plan of each arm that a client asked the
  service for, drawn by a process of its own (:mod:`exoserve.viewer.live`); the panel (arm,
  joint angles, target) follows the plan the service made last.

Both arms are drawn, each with its hand, band and ellipsoid from its own last plan; the panel
(status, legend, bars) describes the arm planned last.

viser serves its client from the files in its wheel: the viewer works offline.
"""

from __future__ import annotations

import math
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import viser
import yourdfpy
from viser.extras import ViserUrdf

from exoserve.model.urdf_builder import build_urdf
from exoserve.planning.planner import Planner, Previous, TrajectoryPoint
from exoserve.planning.plans import PlanResult
from exoserve.planning.targets import BandTarget, DirectionTarget, Target
from exoserve.stiffness.exoskeleton import Exoskeleton
from exoserve.viewer import view_model

ARMS = ("right", "left")
# Replay steps a second: a trajectory body has no times, so the plot's time axis is step / this [s].
REPLAY_FPS = 30.0
# Target kinds the panel can show (the controls make the first two; live mode shows any).
KINDS = ("band", "direction", "matrix", "min_stiffness")


class Viewer:
    """A viser server showing the exoskeleton and its plans.

    Args:
        exo: the exoskeleton (its parameter file sets the URDF, the ranges, the planner).
        host, port: where the viewer listens (open http://host:port in a browser).
        arm: the arm the controls start on.
        live: show plans handed to :meth:`show` (controls disabled) instead of planning.
    """

    def __init__(
        self,
        exo: Exoskeleton,
        host: str = "127.0.0.1",
        port: int = 8080,
        arm: str = "right",
        live: bool = False,
    ) -> None:
        self.exo = exo
        self.live = live
        self.server = viser.ViserServer(host=host, port=port, verbose=False)
        self.planners = {name: Planner(exo.arm(name)) for name in ARMS}
        self.q = {name: self._middle(name) for name in ARMS}
        self.results: dict[str, PlanResult | None] = {name: None for name in ARMS}
        self.targets: dict[str, Target | None] = {name: None for name in ARMS}
        self.ellipsoids: dict[str, view_model.EllipsoidMesh | None] = {name: None for name in ARMS}
        self.panel: view_model.Panel | None = None  # what the controls show (live mode)
        self.replay_fps = REPLAY_FPS
        self.replay_x = np.zeros(0)  # the plot's x: seconds from the start [s]
        self.replay: list[tuple[np.ndarray, Target, PlanResult]] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        with tempfile.NamedTemporaryFile("w", suffix=".urdf", delete=False) as f:
            f.write(build_urdf(exo.config))
        self.urdf = ViserUrdf(
            self.server,
            yourdfpy.URDF.load(f.name),
            root_node_name="/exo",
            mesh_color_override=(120, 125, 140),
        )
        # looking at both arms from the front right, slightly above the shoulders
        self.server.initial_camera.position = (1.3, -1.5, 0.35)
        self.server.initial_camera.look_at = (0.1, -0.05, -0.35)
        self.server.initial_camera.up = (0.0, 0.0, 1.0)
        Path(f.name).unlink(missing_ok=True)
        self._urdf_names = list(self.urdf.get_actuated_joint_names())
        self.joint_names = [c.name for c in exo.config.joints]
        self.ellipsoid: view_model.EllipsoidMesh | None = None
        self.bar_items: list[view_model.Bar] = []
        self._nodes: dict[str, dict[str, Any]] = {}  # per arm: scene handles of several kinds
        self._build_gui(arm)
        self.server.scene.add_grid("/grid", width=2.0, height=2.0, position=(0.0, 0.0, -1.1))
        if live:
            self.redraw()
        else:
            other = ARMS[1] if arm == ARMS[0] else ARMS[0]
            self.plan_and_show(other, self.q[other], self._mirrored(self.target()))
            self.on_controls()

    # -- set-up ---------------------------------------------------------------------------------
    def _middle(self, arm: str) -> np.ndarray:
        j = self.exo.arm(arm).joints
        return 0.5 * (j.qmin + j.qmax)

    @staticmethod
    def _mirrored(target: Target) -> Target:
        """The target mirrored left to right (y -> -y): the other arm's start."""
        flip = np.array([1.0, -1.0, 1.0])
        if isinstance(target, BandTarget):
            return BandTarget(target.anchor * flip, target.stiffness, target.rest_length)
        if isinstance(target, DirectionTarget):
            return DirectionTarget(target.direction * flip, target.stiffness)
        return target

    # viser's handles are typed per kind; the GUI code treats them alike (value, on_update)
    sliders: list[Any]
    bars: list[Any]
    bar_captions: list[Any]
    arm_dd: Any
    kind_dd: Any
    stiffness_in: Any
    anchor_in: Any
    rest_in: Any
    direction_in: Any
    objective_dd: Any
    model_dd: Any
    play_cb: Any
    step_sl: Any
    plot: Any

    def _build_gui(self, arm: str) -> None:
        gui = self.server.gui
        gui.configure_theme(control_width="large")
        self.status_md = gui.add_markdown("")
        with gui.add_folder("Pose"):
            self.arm_dd = gui.add_dropdown("arm", ARMS, initial_value=arm)
            joints = self.exo.arm(arm).joints
            self.sliders = [
                gui.add_slider(
                    name,
                    min=math.degrees(j.qmin),
                    max=math.degrees(j.qmax),
                    step=0.5,
                    initial_value=math.degrees(float(self.q[arm][i])),
                )
                for i, (name, j) in enumerate(zip(self.joint_names, joints.joints, strict=True))
            ]
        with gui.add_folder("Target"):
            kinds = KINDS if self.live else KINDS[:2]
            self.kind_dd = gui.add_dropdown("kind", kinds, initial_value="band")
            self.stiffness_in = gui.add_number("stiffness [N/m]", 100.0, min=1.0, max=5000.0, step=1.0)
            self.anchor_in = gui.add_vector3("band anchor [m]", (0.35, -0.25, -0.75), step=0.01)
            self.rest_in = gui.add_number("rest length [m] (0: no pull)", 0.0, min=0.0, max=2.0, step=0.01)
            self.direction_in = gui.add_vector3("direction", (1.0, 0.0, 0.0), step=0.1)
            self.objective_dd = gui.add_dropdown(
                "objective", ("min_pressure", "smooth"), initial_value="min_pressure"
            )
            self.model_dd = gui.add_dropdown("stiffness model", ("full", "joints"), initial_value="full")
            self.target_md = gui.add_markdown("")
        with gui.add_folder("Stiffness and pressures"):
            self.legend_md = gui.add_markdown("")
            # each bar under its caption: joint, muscle a or b, pressure [kPa]
            self.bar_captions, self.bars = [], []
            for name in self.joint_names:
                for side in ("a", "b"):
                    self.bar_captions.append(gui.add_markdown(f"{name}, muscle {side}"))
                    self.bars.append(gui.add_progress_bar(0.0))
            self.bars_md = gui.add_markdown("")
        self.replay_folder = gui.add_folder("Replay", visible=False)
        with self.replay_folder:
            self.play_cb = gui.add_checkbox("play", False)
            self.step_sl = gui.add_slider("step", min=0, max=1, step=1, initial_value=0)
            self.plot = None
        controls = (
            *self.sliders,
            self.kind_dd,
            self.stiffness_in,
            self.anchor_in,
            self.rest_in,
            self.direction_in,
            self.objective_dd,
            self.model_dd,
        )
        for h in controls:
            h.disabled = self.live  # live mode shows the clients' plans, not the controls'
            h.on_update(lambda _: self.on_controls())
        self.arm_dd.on_update(lambda _: self._arm_changed())
        self.step_sl.on_update(lambda _: self.show_step(int(self.step_sl.value)))

    # -- interactive ----------------------------------------------------------------------------
    def target(self) -> Target:
        """The target set by the controls."""
        k = float(self.stiffness_in.value)
        if self.kind_dd.value == "direction":
            return DirectionTarget(np.array(self.direction_in.value, float), k)
        rest = float(self.rest_in.value)
        return BandTarget(np.array(self.anchor_in.value, float), k, rest if rest > 0 else None)

    def on_controls(self) -> None:
        """Re-plan from the controls (not in live mode) and redraw."""
        if self.live or self.replay:
            return
        arm = self.arm_dd.value
        self.q[arm] = np.radians([s.value for s in self.sliders])
        self.plan_and_show(arm, self.q[arm], self.target())

    def plan_and_show(self, arm: str, q: np.ndarray, target: Target) -> PlanResult:
        previous = None
        last = self.results[arm]
        if self.objective_dd.value == "smooth" and last is not None:
            previous = Previous(last.pressure_a, last.pressure_b)
        try:
            res = self.planners[arm].plan(
                q,
                target,
                objective=self.objective_dd.value,
                previous=previous,
                stiffness_model=self.model_dd.value,
            )
        except Exception as exc:  # noqa: BLE001 - an input error is shown, not raised in the GUI
            self.status_md.content = f"**cannot plan**: {exc}"
            return None  # type: ignore[return-value]
        self.show(arm, q, target, res)
        return res

    def _arm_changed(self) -> None:
        arm = self.arm_dd.value
        for s, v in zip(self.sliders, np.degrees(self.q[arm]), strict=True):
            s.value = float(v)
        self.on_controls()

    # -- drawing --------------------------------------------------------------------------------
    def show(self, arm: str, q: np.ndarray, target: Target, res: PlanResult) -> None:
        """Draw a plan of ``arm`` at angles q [rad] for ``target``; in live mode the controls
        follow it (arm, joint angles, target), so the panel shows the plan the header names."""
        with self._lock:
            self.q[arm] = np.asarray(q, float)
            self.results[arm] = res
            self.targets[arm] = target
            if self.live:
                self._follow(view_model.panel(arm, q, target, res))
            self.redraw(arm, target)

    def _follow(self, panel: view_model.Panel) -> None:
        """Set the (disabled) controls to ``panel``; their callbacks do not re-plan in live mode."""
        self.panel = panel
        self.arm_dd.value = panel.arm
        for slider, v in zip(self.sliders, panel.q_deg, strict=True):
            slider.value = float(min(max(v, slider.min), slider.max))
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

    def redraw(self, arm: str | None = None, target: Target | None = None) -> None:
        cfg = np.zeros(len(self._urdf_names))
        for name in ARMS:
            for jn, v in zip(self.exo.arm(name).joint_names, self.q[name], strict=True):
                cfg[self._urdf_names.index(jn)] = v
        self.urdf.update_cfg(cfg)
        if arm is None:
            return
        res = self.results[arm]
        assert res is not None  # (drawn after it was stored)
        hand = np.asarray(res.position, float)
        mesh = None
        if res.cartesian_compliance is not None:
            mesh = view_model.ellipsoid_mesh(hand, np.asarray(res.cartesian_compliance))
        self._draw_scene(arm, hand, target, mesh)
        self.ellipsoid = self.ellipsoids[arm] = mesh
        self.target_md.content = (
            "" if target is None else "target: " + view_model.panel(arm, self.q[arm], target, res).summary
        )
        self.legend_md.content = view_model.legend_text(mesh)
        forces = self.exo.arm(arm).joints.forces(self.q[arm], res.pressure_a, res.pressure_b)
        items = view_model.bars(self.joint_names, res, forces, self.exo.config.pressure.max_kpa)
        for bar, caption, item in zip(self.bars, self.bar_captions, items, strict=True):
            bar.value = 100.0 * min(max(item.fraction, 0.0), 1.0)
            caption.content = item.caption
        self.bar_items = items
        self.bars_md.content = view_model.bars_text(items)
        head = f"**{arm} arm**" + (" — live: the last plan a client asked for" if self.live else "")
        self.status_md.content = head + "\n\n" + view_model.status_text(res)

    def _draw_scene(self, arm: str, hand: np.ndarray, target: Target | None, mesh) -> None:
        """``arm``'s hand, band, ellipsoid and its axes (under ``/<arm>``; the other arm's stay as
        its last plan left them): nodes made once, then only their properties updated (making a
        node costs about 1 ms of viser's bookkeeping)."""
        scene = self.server.scene
        nodes = self._nodes.setdefault(arm, {})
        if "hand" not in nodes:
            nodes["hand"] = scene.add_icosphere(f"/{arm}/hand", radius=0.02, color=(30, 30, 30))
            nodes["anchor"] = scene.add_icosphere(f"/{arm}/anchor", radius=0.015, color=(220, 120, 0))
            nodes["band"] = scene.add_line_segments(
                f"/{arm}/band",
                points=np.zeros((1, 2, 3), np.float32),
                colors=(220, 120, 0),
                thickness=4.0,
                thickness_units="screen",
            )
        nodes["hand"].position = tuple(hand)
        band = isinstance(target, BandTarget)
        nodes["band"].visible = nodes["anchor"].visible = band
        if isinstance(target, BandTarget):
            nodes["anchor"].position = tuple(target.anchor)
            nodes["band"].points = np.array([[hand, target.anchor]], dtype=np.float32)
        if mesh is None:
            for key in ("ellipsoid", "axes"):
                if key in nodes:
                    nodes[key].visible = False
            return
        ends = np.array(
            [[hand - s * a, hand + s * a] for s, a in zip(mesh.semi_axes, mesh.axes, strict=True)], np.float32
        )
        if "ellipsoid" not in nodes:
            nodes["ellipsoid"] = scene.add_mesh_simple(
                f"/{arm}/ellipsoid",
                vertices=mesh.vertices.astype(np.float32),
                faces=mesh.faces,
                color=(40, 120, 230),
                opacity=0.45,
            )
            colors = np.array([[[220, 40, 40]] * 2, [[40, 160, 40]] * 2, [[40, 40, 220]] * 2], dtype=np.uint8)
            nodes["axes"] = scene.add_line_segments(
                f"/{arm}/ellipsoid_axes", points=ends, colors=colors, thickness=3.0, thickness_units="screen"
            )
        else:
            nodes["ellipsoid"].vertices = mesh.vertices.astype(np.float32)
            nodes["axes"].points = ends
        nodes["ellipsoid"].visible = nodes["axes"].visible = True

    # -- replay -----------------------------------------------------------------------------------
    def load_replay(
        self,
        arm: str,
        points: list[TrajectoryPoint],
        objective: str = "min_pressure",
        fps: float = REPLAY_FPS,
    ) -> None:
        """Plan ``points`` once and offer them to play (``fps`` steps a second), pause and scrub,
        with their pressures [kPa] plotted against the seconds from the start."""
        results = self.planners[arm].plan_trajectory(points, objective, stiffness_model=self.model_dd.value)
        self.replay = [(np.asarray(p.q, float), p.target, r) for p, r in zip(points, results, strict=True)]
        self.replay_fps = float(fps)
        self.arm_dd.value = arm
        self.replay_folder.visible = True
        self.step_sl.max = len(self.replay) - 1
        self.replay_x = view_model.replay_seconds(len(self.replay), self.replay_fps)
        data = [self.replay_x]
        series: list[Any] = [{"label": "time from the start [s]"}]
        colors = ["#d62728", "#1f77b4", "#2ca02c", "#9467bd"]
        for i, name in enumerate(self.joint_names):
            for side, key in (("a", "pressure_a"), ("b", "pressure_b")):
                data.append(np.array([getattr(r, key)[i] for _, _, r in self.replay]))
                series.append(
                    {
                        "label": f"{name} {side} [kPa]",
                        "stroke": colors[i % 4],
                        "width": 1.5 if side == "a" else 0.8,
                    }
                )
        with self.replay_folder:
            # not a clock: seconds from the start (uPlot's default x scale reads UNIX times)
            self.plot = self.server.gui.add_uplot(
                tuple(data),
                tuple(series),
                title="pressures along the trajectory",
                scales={"x": {"time": False}},
                axes=({"label": "time from the start [s]"}, {"label": "pressure [kPa]"}),
                aspect=1.6,
            )
        self.show_step(0)

    def show_step(self, i: int) -> None:
        if not self.replay:
            return
        i = min(max(i, 0), len(self.replay) - 1)
        q, target, res = self.replay[i]
        for slider, v in zip(self.sliders, np.degrees(q), strict=True):
            slider.value = float(v)  # the controls follow (no re-plan while replaying)
        self.show(self.arm_dd.value, q, target, res)

    def play(self) -> None:
        """Advance the replay at ``replay_fps`` steps a second while ``play`` is ticked (blocks:
        the command's main loop)."""
        while not self._stop.is_set():
            if self.replay and self.play_cb.value:
                nxt = (int(self.step_sl.value) + 1) % len(self.replay)
                self.step_sl.value = nxt
            time.sleep(1.0 / self.replay_fps)

    def close(self) -> None:
        self._stop.set()
        self.server.stop()


def load_trajectory_file(path: str | Path) -> tuple[str, str, list[TrajectoryPoint]]:
    """(arm, objective, points) from a ``/v1/plan/trajectory`` request body (JSON)."""
    from exoserve.api.schemas import TrajectoryRequest
    from exoserve.api.service import to_target

    req = TrajectoryRequest.model_validate_json(Path(path).read_text("utf-8"))
    points = [
        TrajectoryPoint(
            np.array(p.q),
            to_target(p.target, req.frame),
            None if p.hand_force is None else np.array(p.hand_force),
        )
        for p in req.points
    ]
    return req.arm, req.objective, points


def gymnastics_points(frames: int = 120) -> tuple[str, list[TrajectoryPoint]]:
    """The gymnastics scene's four points, interpolated into ``frames`` steps, with its band."""
    from exoserve.experiments.gymnastics import load_scene

    scene = load_scene()
    band = BandTarget(np.array(scene.anchor), scene.band_stiffness)
    return scene.arm, [TrajectoryPoint(qi, band) for qi in scene.path(frames)]


def load_simulation_file(
    path: str | Path, exo: Exoskeleton, fps: float = REPLAY_FPS
) -> tuple[str, list[TrajectoryPoint]]:
    """(arm, points) from a CSV of ``exoserve simulate``: the simulated joint angles [rad] every
    1/``fps`` s of simulated time (clipped onto the actuation ranges, as a plan needs), each with
    the run's band (its pull included). The viewer shows the plan at each posture; the simulated
    pressures and forces are in the CSV."""
    from exoserve.simulation.output import read_csv

    sim = read_csv(path)
    cols, meta = sim.columns, sim.meta
    t = cols["t"]
    times = np.arange(0.0, float(t[-1]) + 1e-9, 1.0 / fps)
    rows = np.minimum(np.searchsorted(t, times - 1e-9), t.size - 1)
    joints = exo.arm(str(meta["arm"])).joints
    q = np.clip(np.column_stack([cols[f"q{i}"] for i in range(1, 5)])[rows], joints.qmin, joints.qmax)
    band = BandTarget(
        np.array(meta["anchor"], float), float(meta["band_stiffness"]), float(meta["rest_length"])
    )
    return str(meta["arm"]), [TrajectoryPoint(qi, band) for qi in q]
