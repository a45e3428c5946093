"""A run of ``exoserve simulate`` as the viewer replays it: the run's own columns, never a plan
made again.

Each step is a sample of the run's CSV (one every 1/fps s of simulated time): the simulated
joint angles [rad] and hand [m], the commanded and actual pressures [kPa], the force the device
applies to the hand and the ideal band's pull there [N] (and both along the band), the
stretch [m]; the band (anchor [m], stiffness [N/m], rest length [m]) and the controller come
from the file's header. The stiffness drawn at a step is the forward model's at the run's
actual pressures (:meth:`SimulationRun.stiffness`), so every number shown is the run's own or
follows from it. NumPy only: no viser here.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from exoserve.planning.targets import BandTarget
from exoserve.stiffness.exoskeleton import Exoskeleton, StiffnessState


@dataclass(frozen=True)
class SimulationRun:
    """The sampled run (arrays of ``n`` steps, the units of the module doc).

    Attributes:
        controller, arm: the run's controller and arm (from the header).
        band: the band of the run (anchor, stiffness, rest length: from the header).
        t: (n,) simulated time [s]; q: (n, 4) [rad]; hand: (n, 3) [m].
        commanded_a, commanded_b, pressure_a, pressure_b: (n, 4) [kPa].
        force, ideal: (n, 3) the device's force on the hand and the ideal band's pull [N].
        force_along, ideal_along: (n,) both along the band [N]; stretch: (n,) [m].
    """

    controller: str
    arm: str
    band: BandTarget
    t: np.ndarray
    q: np.ndarray
    hand: np.ndarray
    commanded_a: np.ndarray
    commanded_b: np.ndarray
    pressure_a: np.ndarray
    pressure_b: np.ndarray
    force: np.ndarray
    ideal: np.ndarray
    force_along: np.ndarray
    ideal_along: np.ndarray
    stretch: np.ndarray

    def __len__(self) -> int:
        return int(self.t.size)

    def stiffness(self, exo: Exoskeleton, i: int) -> StiffnessState:
        """The forward model's stiffness (``full``: what the hand feels) at step ``i``'s actual
        pressures, its posture (clipped onto the actuation ranges, as the model needs) and the
        device's force on the hand."""
        arm = exo.arm(self.arm)
        q = np.clip(self.q[i], arm.joints.qmin, arm.joints.qmax)
        return arm.stiffness(q, self.pressure_a[i], self.pressure_b[i], self.force[i])


def load_simulation_run(path: str | Path, fps: float) -> SimulationRun:
    """The run in ``path`` (a CSV of ``exoserve simulate``) sampled every 1/``fps`` s of its
    simulated time (the first row at or after each instant).

    Raises:
        ConfigError: not a file of ``exoserve simulate``.
    """
    from exoserve.simulation.output import read_csv

    sim = read_csv(path)
    cols, meta = sim.columns, sim.meta
    t = cols["t"]
    times = np.arange(0.0, float(t[-1]) + 1e-9, 1.0 / fps)
    rows = np.minimum(np.searchsorted(t, times - 1e-9), t.size - 1)

    def take(names: list[str]) -> np.ndarray:
        return np.column_stack([cols[n] for n in names])[rows]

    band = BandTarget(
        np.array(meta["anchor"], float), float(meta["band_stiffness"]), float(meta["rest_length"])
    )
    return SimulationRun(
        controller=str(meta.get("controller", "?")),
        arm=str(meta["arm"]),
        band=band,
        t=t[rows],
        q=take([f"q{i}" for i in range(1, 5)]),
        hand=take(["x", "y", "z"]),
        commanded_a=take([f"pa{i}_cmd" for i in range(1, 5)]),
        commanded_b=take([f"pb{i}_cmd" for i in range(1, 5)]),
        pressure_a=take([f"pa{i}" for i in range(1, 5)]),
        pressure_b=take([f"pb{i}" for i in range(1, 5)]),
        force=take(["fx", "fy", "fz"]),
        ideal=take(["band_fx", "band_fy", "band_fz"]),
        force_along=cols["force_along"][rows],
        ideal_along=cols["ideal_along"][rows],
        stretch=cols["stretch"][rows],
    )


def step_text(run: SimulationRun, i: int) -> str:
    """Step ``i`` as Markdown: the time, the force on the hand along the band against the ideal
    band's (and the error), the stretch, and where the numbers come from."""
    f, ideal = float(run.force_along[i]), float(run.ideal_along[i])
    return (
        f"**replay of `exoserve simulate`**, controller `{run.controller}`: t = {run.t[i]:.3f} s "
        f"of {run.t[-1]:.3f} s\n\n"
        f"force on the hand along the band: **{f:.2f} N** against the ideal band's **{ideal:.2f} N** "
        f"(error {f - ideal:+.2f} N), stretch {run.stretch[i] * 100:.1f} cm\n\n"
        "the run's own columns: its postures, its commanded and actual pressures and forces "
        "(nothing is planned again); the ellipsoid is the stiffness of the actual pressures"
    )
