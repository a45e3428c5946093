"""The browser viewer (viser): both arms from the project's URDF (through yourdfpy), the hand,
the band to its anchor, the stiffness ellipsoid, the bundles' pressures and the plan's status.

Three uses:

* **interactive** (``exoserve view``): joint sliders within the actuation ranges and the target's
  settings; every change re-plans in-process (about 0.1 ms) and redraws;
* **replay** (``exoserve view --replay traj.json`` or ``--gymnastics``): a trajectory (the JSON
  body of ``/v1/plan/trajectory``) planned once, played at ``REPLAY_FPS`` steps a second, paused
  and scrubbed, its pressures plotted against the seconds from its start; ``--replay sim.csv``
  plays a run of ``exoserve simulate`` in its own time from its own columns
  (:mod:`exoserve.viewer.simulation_replay`: its postures, commanded and actual pressures, the
  force on the hand against the ideal band's, the band from the file's header; nothing is
  planned again);
* **live** (``exoserve serve --viewer``): the last plan of each arm that a client asked the
  service for, drawn by a process of its own (:mod:`exoserve.viewer.live`); the panel (arm,
  joint angles, target) follows the plan the service made last, and shows its age: once no
  plan has come for ``stale_after`` seconds the view turns grey and says so.

The pieces: :mod:`~exoserve.viewer.controls` (the panel), :mod:`~exoserve.viewer.arm_scene`
(each arm's drawn things), :mod:`~exoserve.viewer.view_model` (what is drawn, NumPy) and
:mod:`~exoserve.viewer.simulation_replay` (a run read back); this module ties them together.

Both arms are drawn, each with its hand, band and ellipsoid from its own last plan; the panel
(status, legend, bars) describes the arm planned last.

viser serves its client from the files in its wheel: the viewer works offline.
"""

from __future__ import annotations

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
from exoserve.viewer.arm_scene import ArmScene
from exoserve.viewer.controls import ARMS, Controls, slider_ranges
from exoserve.viewer.simulation_replay import SimulationRun, load_simulation_run, step_text

# Replay steps a second: a trajectory body has no times, so the plot's time axis is step / this [s].
REPLAY_FPS = 30.0
# Live mode: a plan older than this [s] is stale (ASSUMED: a VR client plans every frame, tens
# of times a second; a second without a plan means it stopped). exoserve serve's viewer_stale_s.
STALE_AFTER_S = 1.0
# How often live mode refreshes the plan's age [s].
AGE_TICK_S = 0.25


class Viewer:
    """A viser server showing the exoskeleton and its plans.

    Args:
        exo: the exoskeleton (its parameter file sets the URDF, the ranges, the planner).
        host, port: where the viewer listens (open http://host:port in a browser).
        arm: the arm the controls start on.
        live: show plans handed to :meth:`show` (controls disabled) instead of planning.
        stale_after: live mode: the age [s] at which the last plan is shown as stale.
    """

    def __init__(
        self,
        exo: Exoskeleton,
        host: str = "127.0.0.1",
        port: int = 8080,
        arm: str = "right",
        live: bool = False,
        stale_after: float = STALE_AFTER_S,
    ) -> None:
        self.exo = exo
        self.live = live
        self.stale_after = float(stale_after)
        self.server = viser.ViserServer(host=host, port=port, verbose=False)
        self.planners = {name: Planner(exo.arm(name)) for name in ARMS}
        self.q = {name: self._middle(name) for name in ARMS}
        self.results: dict[str, PlanResult | None] = {name: None for name in ARMS}
        self.targets: dict[str, Target | None] = {name: None for name in ARMS}
        self.ellipsoids: dict[str, view_model.EllipsoidMesh | None] = {name: None for name in ARMS}
        self.ellipsoid: view_model.EllipsoidMesh | None = None
        self.panel: view_model.Panel | None = None  # what the controls show (live mode)
        self.replay_fps = REPLAY_FPS
        self.replay_x = np.zeros(0)  # the plot's x: seconds from the start [s]
        self.replay: list[tuple[np.ndarray, Target, PlanResult]] = []
        self.run: SimulationRun | None = None  # a replayed run of exoserve simulate
        self.plot: Any = None
        self.plots: list[Any] = []
        self.last_plan: float | None = None  # live mode: when the last plan came [s, monotonic]
        self.stale = False
        self.went_stale = threading.Event()  # set when the view turns stale (tests wait on it)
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
        joints = exo.arm(arm).joints
        self.controls = Controls(
            self.server.gui,
            self.joint_names,
            slider_ranges(joints.qmin, joints.qmax),
            arm,
            np.degrees(self.q[arm]),
            locked=live,
        )
        self.controls.on_change(self.on_controls, self._arm_changed, self.show_step)
        self.scenes = {name: ArmScene(self.server.scene, name) for name in ARMS}
        self.server.scene.add_grid("/grid", width=2.0, height=2.0, position=(0.0, 0.0, -1.1))
        if live:
            self.redraw()
            threading.Thread(target=self._watch_age, name="exoserve-viewer-age", daemon=True).start()
        else:
            other = ARMS[1] if arm == ARMS[0] else ARMS[0]
            self.plan_and_show(other, self.q[other], self._mirrored(self.controls.target()))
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

    # -- interactive ----------------------------------------------------------------------------
    def on_controls(self) -> None:
        """Re-plan from the controls (not in live mode, nor during a replay) and redraw."""
        if self.live or self.replay or self.run is not None:
            return
        c = self.controls
        arm = c.arm_dd.value
        self.q[arm] = np.radians([s.value for s in c.sliders])
        self.plan_and_show(arm, self.q[arm], c.target())

    def plan_and_show(self, arm: str, q: np.ndarray, target: Target) -> PlanResult:
        previous = None
        last = self.results[arm]
        c = self.controls
        if c.objective_dd.value == "smooth" and last is not None:
            previous = Previous(last.pressure_a, last.pressure_b)
        try:
            res = self.planners[arm].plan(
                q, target, objective=c.objective_dd.value, previous=previous, stiffness_model=c.model_dd.value
            )
        except Exception as exc:  # noqa: BLE001 - an input error is shown, not raised in the GUI
            c.status_md.content = f"**cannot plan**: {exc}"
            return None  # type: ignore[return-value]
        self.show(arm, q, target, res)
        return res

    def _arm_changed(self) -> None:
        arm = self.controls.arm_dd.value
        self.controls.set_pose(self.q[arm])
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
                self.panel = view_model.panel(arm, q, target, res)
                self.controls.follow(self.panel)
                self.last_plan = time.monotonic()
                self._set_stale(False)
            self.redraw(arm, target)

    def _pose(self) -> None:
        cfg = np.zeros(len(self._urdf_names))
        for name in ARMS:
            for jn, v in zip(self.exo.arm(name).joint_names, self.q[name], strict=True):
                cfg[self._urdf_names.index(jn)] = v
        self.urdf.update_cfg(cfg)

    def redraw(self, arm: str | None = None, target: Target | None = None) -> None:
        self._pose()
        if arm is None:
            return
        res = self.results[arm]
        assert res is not None  # (drawn after it was stored)
        c = self.controls
        hand = np.asarray(res.position, float)
        self._draw(arm, hand, target, res.cartesian_compliance)
        c.target_md.content = (
            "" if target is None else "target: " + view_model.panel(arm, self.q[arm], target, res).summary
        )
        forces = self.exo.arm(arm).joints.forces(self.q[arm], res.pressure_a, res.pressure_b)
        c.show_bars(view_model.bars(self.joint_names, res, forces, self.exo.config.pressure.max_kpa))
        c.status_md.content = self._head(arm) + "\n\n" + view_model.status_text(res)

    def _draw(self, arm: str, hand: np.ndarray, target: Target | None, compliance: Any) -> None:
        """``arm``'s hand [m], band and ellipsoid (of the compliance [m/N]; None: unstable)."""
        mesh = None if compliance is None else view_model.ellipsoid_mesh(hand, np.asarray(compliance))
        anchor = target.anchor if isinstance(target, BandTarget) else None
        self.scenes[arm].draw(hand, anchor, mesh)
        self.ellipsoid = self.ellipsoids[arm] = mesh
        self.controls.legend_md.content = view_model.legend_text(mesh)

    def _head(self, arm: str) -> str:
        if not self.live:
            return f"**{arm} arm**"
        if self.stale:
            return (
                f"**{arm} arm** — **stale**: no plan for over {self.stale_after:g} s "
                "(has the client stopped?)"
            )
        return f"**{arm} arm** — live: the last plan a client asked for"

    # -- live: the plan's age -----------------------------------------------------------------------
    def plan_age(self) -> float | None:
        """Seconds since the last plan came (live mode; None before the first)."""
        return None if self.last_plan is None else time.monotonic() - self.last_plan

    def _watch_age(self) -> None:
        while not self._stop.wait(AGE_TICK_S):
            age = self.plan_age()
            with self._lock:
                if age is None:
                    self.controls.age_md.content = "no plan yet: waiting for a client"
                    continue
                mark = " (stale)" if self.stale else ""
                self.controls.age_md.content = f"plan age: **{age:.1f} s**{mark}"
                if age > self.stale_after and not self.stale:
                    self._set_stale(True)

    def _set_stale(self, stale: bool) -> None:
        """Grey the view out (``stale``) or bring its colours back; the header says which."""
        if stale == self.stale:
            return
        self.stale = stale
        for scene in self.scenes.values():
            scene.grey(stale)
        arm = self.panel.arm if self.panel is not None else None
        res = None if arm is None else self.results[arm]
        if arm is not None and res is not None:
            self.controls.status_md.content = self._head(arm) + "\n\n" + view_model.status_text(res)
        if stale:
            self.went_stale.set()
        else:
            self.went_stale.clear()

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
        c = self.controls
        results = self.planners[arm].plan_trajectory(points, objective, stiffness_model=c.model_dd.value)
        self.replay = [(np.asarray(p.q, float), p.target, r) for p, r in zip(points, results, strict=True)]
        self.run = None
        self.replay_fps = float(fps)
        self._open_replay(arm, len(self.replay))
        a = np.array([r.pressure_a for _, _, r in self.replay])
        b = np.array([r.pressure_b for _, _, r in self.replay])
        self.plot = self._pressure_plot(a, b, "pressures along the trajectory")
        self.show_step(0)

    def load_simulation(self, run: SimulationRun, fps: float = REPLAY_FPS) -> None:
        """Offer a run of ``exoserve simulate`` to play in its own time (its steps, 1/``fps`` s of
        simulated time apart): its own postures, pressures and forces, nothing planned again,
        with the force on the hand against the ideal band's and the actual pressures plotted."""
        self.replay = []
        self.run = run
        self.replay_fps = float(fps)
        self._open_replay(run.arm, len(run))
        self.replay_x = np.asarray(run.t, float)
        c = self.controls
        c.lock(True)  # the run's band and postures, not the controls'
        c.kind_dd.value = "band"
        c.stiffness_in.value = float(run.band.stiffness)
        c.anchor_in.value = tuple(float(x) for x in run.band.anchor)
        c.rest_in.value = 0.0 if run.band.rest_length is None else float(run.band.rest_length)
        with c.replay_folder:
            force_plot = self.server.gui.add_uplot(
                (self.replay_x, np.asarray(run.force_along, float), np.asarray(run.ideal_along, float)),
                (
                    {"label": "simulated time [s]"},
                    {"label": "force on the hand along the band [N]", "stroke": "#1f77b4", "width": 1.5},
                    {"label": "the ideal band's [N]", "stroke": "#d62728", "width": 1.0, "dash": (6.0, 4.0)},
                ),
                title="the force the run rendered against the ideal band's",
                scales={"x": {"time": False}},
                axes=({"label": "simulated time [s]"}, {"label": "force [N]"}),
                aspect=1.6,
            )
        self.plots.append(force_plot)
        self.plot = self._pressure_plot(run.pressure_a, run.pressure_b, "actual pressures of the run")
        self.show_step(0)

    def _open_replay(self, arm: str, n: int) -> None:
        c = self.controls
        c.arm_dd.value = arm
        c.replay_folder.visible = True
        c.step_sl.max = n - 1
        self.replay_x = view_model.replay_seconds(n, self.replay_fps)
        for plot in self.plots:
            plot.remove()
        self.plots = []

    def _pressure_plot(self, a: np.ndarray, b: np.ndarray, title: str) -> Any:
        """The bundles' pressures (n, 4) [kPa] against the replay's time [s]."""
        data = [self.replay_x]
        series: list[Any] = [{"label": "time from the start [s]"}]
        colors = ["#d62728", "#1f77b4", "#2ca02c", "#9467bd"]
        for i, name in enumerate(self.joint_names):
            for side, p in (("a", a), ("b", b)):
                data.append(np.asarray(p, float)[:, i])
                series.append(
                    {
                        "label": f"{name} {side} [kPa]",
                        "stroke": colors[i % 4],
                        "width": 1.5 if side == "a" else 0.8,
                    }
                )
        with self.controls.replay_folder:
            # not a clock: seconds from the start (uPlot's default x scale reads UNIX times)
            plot = self.server.gui.add_uplot(
                tuple(data),
                tuple(series),
                title=title,
                scales={"x": {"time": False}},
                axes=({"label": "time from the start [s]"}, {"label": "pressure [kPa]"}),
                aspect=1.6,
            )
        self.plots.append(plot)
        return plot

    def show_step(self, i: int) -> None:
        if self.run is not None:
            self._show_run_step(i)
            return
        if not self.replay:
            return
        i = min(max(i, 0), len(self.replay) - 1)
        q, target, res = self.replay[i]
        self.controls.set_pose(q)  # the controls follow (no re-plan while replaying)
        self.show(self.controls.arm_dd.value, q, target, res)

    def _show_run_step(self, i: int) -> None:
        """Step ``i`` of the replayed run: its own posture, hand, pressures and forces."""
        run = self.run
        assert run is not None
        i = min(max(i, 0), len(run) - 1)
        arm, c = run.arm, self.controls
        with self._lock:
            self.q[arm] = np.asarray(run.q[i], float)
            self.controls.set_pose(run.q[i])
            self._pose()
            state = run.stiffness(self.exo, i)
            self._draw(arm, np.asarray(run.hand[i], float), run.band, state.cartesian_compliance)
            joints = self.exo.arm(arm).joints
            forces = joints.forces(
                np.clip(run.q[i], joints.qmin, joints.qmax), run.pressure_a[i], run.pressure_b[i]
            )
            c.show_bars(
                view_model.pressure_bars(
                    self.joint_names,
                    (run.pressure_a[i], run.pressure_b[i]),
                    forces,
                    self.exo.config.pressure.max_kpa,
                    commanded=(run.commanded_a[i], run.commanded_b[i]),
                )
            )
            c.target_md.content = "target: " + view_model.panel(arm, run.q[i], run.band, None).summary
            c.status_md.content = f"**{arm} arm**\n\n" + step_text(run, i)

    def play(self) -> None:
        """Advance the replay at ``replay_fps`` steps a second while ``play`` is ticked (blocks:
        the command's main loop)."""
        c = self.controls
        while not self._stop.is_set():
            n = len(self.run) if self.run is not None else len(self.replay)
            if n and c.play_cb.value:
                c.step_sl.value = (int(c.step_sl.value) + 1) % n
            time.sleep(1.0 / self.replay_fps)

    def close(self) -> None:
        self._stop.set()
        self.server.stop()


def load_trajectory_file(path: str | Path) -> tuple[str, str, list[TrajectoryPoint]]:
    """(arm, objective, points) from a ``/v1/plan/trajectory`` request body (JSON)."""
    from pydantic import ValidationError

    from exoserve.api.schemas import TrajectoryRequest
    from exoserve.api.service import to_target
    from exoserve.errors import InputError

    try:
        req = TrajectoryRequest.model_validate_json(Path(path).read_text("utf-8"))
    except ValidationError as exc:  # (its traceback, before)
        first = exc.errors(include_url=False, include_input=False)[0]
        where = ".".join(str(x) for x in first.get("loc", ())) or "body"
        raise InputError(
            f"--replay {path}: not a /v1/plan/trajectory request body ({where}: {first['msg']}; "
            f"{exc.error_count()} error(s)); or give a CSV from exoserve simulate"
        ) from None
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


def load_simulation_file(path: str | Path, fps: float = REPLAY_FPS) -> SimulationRun:
    """The run in a CSV of ``exoserve simulate``, sampled every 1/``fps`` s of simulated time
    (:func:`exoserve.viewer.simulation_replay.load_simulation_run`)."""
    return load_simulation_run(path, fps)
