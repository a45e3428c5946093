"""The gymnastics experiment's data: the scene file's model, the tables and their text form.

:mod:`exoserve.experiments.gymnastics` fills them; :mod:`exoserve.experiments.gymnastics_figures`
draws them. Units: metres, N/m, kPa, N, N m/rad; angles in degrees in the scene and the tables.
"""

from __future__ import annotations

import io
from dataclasses import asdict, dataclass, field
from typing import Annotated, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

CASES = ("a", "b", "c")
CASE_LABELS = {
    "a": "(a) antagonists at their lowest pressure",
    "b": "(b) planned: band stiffness",
    "c": "(c) agonists at the supply maximum",
}

_Finite = Annotated[float, Field(allow_inf_nan=False)]


class Scene(BaseModel):
    """A gymnastics scene (the TOML file), validated on load."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    name: str = "scene"
    arm: Literal["right", "left"] = "right"
    anchor: Annotated[list[_Finite], Field(min_length=3, max_length=3)]  # m, base frame
    band_stiffness: Annotated[float, Field(gt=0, allow_inf_nan=False)]  # N/m
    rest_length: Annotated[float, Field(ge=0, allow_inf_nan=False)] | None = None  # m
    points: Annotated[
        list[Annotated[list[_Finite], Field(min_length=4, max_length=4)]], Field(min_length=1)
    ]  # degrees

    def path(self, n: int) -> np.ndarray:
        """(n, 4) joint angles [rad]: the scene's points in order, joined by straight lines in
        joint space, at n evenly spaced steps (the first and last are the first and last point)."""
        pts = np.radians(np.array(self.points))
        s = np.linspace(0.0, len(pts) - 1.0, n)
        return np.array([np.interp(s, np.arange(len(pts)), pts[:, j]) for j in range(pts.shape[1])]).T


@dataclass
class CaseResult:
    """One case at one point: pressures [kPa], bundle forces [N] and stiffnesses [N/m], joint
    stiffness [N m/rad], stiffness along the band [N/m], ellipsoid [N/m] with unit axes."""

    pressure_a: list[float]
    pressure_b: list[float]
    force_a: list[float]
    force_b: list[float]
    bundle_stiffness_a: list[float]
    bundle_stiffness_b: list[float]
    joint_stiffness: list[float]
    along_band: float | None  # None where the equilibrium is unstable
    ellipsoid_stiffness: list[float]
    ellipsoid_axes: list[list[float]]
    status: str = "ok"
    # the paper's joints-only model's stiffness along the band [N/m] at the same pressures
    # (K = diag(Kq)); equal to along_band when the run's model is ``joints``
    along_band_joints: float | None = None


@dataclass
class PointResult:
    index: int
    q_deg: list[float]
    hand: list[float]  # m
    joints: list[list[float]]  # m, joint origins then the hand
    band_length: float  # m
    cases: dict[str, CaseResult] = field(default_factory=dict)


@dataclass
class Report:
    """The experiment's results: Table 1 (every point), Table 2 (one point, per joint)."""

    scene: Scene
    joint_names: list[str]
    points: list[PointResult]
    table2_point: int
    stiffness_model: str = "full"  # the model of k(a), k(b), k(c): ``full`` or ``joints``

    def table1(self) -> list[dict]:
        rows = []
        for p in self.points:
            rows.append(
                {
                    "point": p.index,
                    **{f"q{i + 1}_deg": round(v, 6) for i, v in enumerate(p.q_deg)},
                    "band_length_m": p.band_length,
                    **{f"k_{c}_N_per_m": p.cases[c].along_band for c in CASES},
                    "k_b_joints_N_per_m": p.cases["b"].along_band_joints,
                    "status_b": p.cases["b"].status,
                }
            )
        return rows

    def table2(self) -> list[dict]:
        p = self.points[self.table2_point]
        rows = []
        for c in CASES:
            r = p.cases[c]
            for j, name in enumerate(self.joint_names):
                rows.append(
                    {
                        "case": c,
                        "joint": name,
                        "pa_kPa": r.pressure_a[j],
                        "pb_kPa": r.pressure_b[j],
                        "Fa_N": r.force_a[j],
                        "Fb_N": r.force_b[j],
                        "ka_N_per_m": r.bundle_stiffness_a[j],
                        "kb_N_per_m": r.bundle_stiffness_b[j],
                        "Kq_Nm_per_rad": r.joint_stiffness[j],
                    }
                )
        return rows

    def to_json(self) -> dict:
        return {
            "scene": self.scene.model_dump(),
            "stiffness_model": self.stiffness_model,
            "table1": self.table1(),
            "table2": {"point": self.table2_point, "rows": self.table2()},
            "points": [asdict(p) for p in self.points],
        }

    def format_tables(self) -> str:
        s = self.scene
        out = io.StringIO()
        out.write(
            f"Virtual gymnastics: scene {s.name!r}, {s.arm} arm, band anchor N = "
            f"{s.anchor} m, band stiffness {s.band_stiffness:g} N/m\n\n"
        )
        out.write(
            f"Table 1. Stiffness along the band [N/m] per point ({self.stiffness_model} model): "
            "(a) least, (b) planned, (c) most;\n"
            "k(b) joints: plan (b) in the paper's joints-only model\n"
        )
        head = (
            f"{'pt':>3} {'q1':>7} {'q2':>7} {'q3':>7} {'q4':>7} {'l [m]':>7} "
            f"{'k(a)':>9} {'k(b)':>9} {'k(c)':>9} {'k(b) joints':>11}  status(b)\n"
        )
        out.write(head)
        for row in self.table1():
            ks = " ".join(_stiffness_cell(row[f"k_{c}_N_per_m"]) for c in CASES)
            ks += "  " + _stiffness_cell(row["k_b_joints_N_per_m"])
            out.write(
                f"{row['point']:>3} "
                + " ".join(f"{row[f'q{i}_deg']:7.1f}" for i in range(1, 5))
                + f" {row['band_length_m']:7.3f} {ks}  {row['status_b']}\n"
            )
        p = self.points[self.table2_point]
        out.write(
            f"\nTable 2. Actuators at point {self.table2_point} (q = {[round(v, 1) for v in p.q_deg]} deg)\n"
        )
        out.write(
            f"{'case':>4} {'joint':<22} {'pa kPa':>8} {'pb kPa':>8} {'Fa N':>8} {'Fb N':>8} "
            f"{'ka N/m':>9} {'kb N/m':>9} {'Kq Nm/rad':>10}\n"
        )
        for r in self.table2():
            out.write(
                f"{r['case']:>4} {r['joint']:<22} {r['pa_kPa']:8.1f} {r['pb_kPa']:8.1f} "
                f"{r['Fa_N']:8.1f} {r['Fb_N']:8.1f} {r['ka_N_per_m']:9.1f} "
                f"{r['kb_N_per_m']:9.1f} {r['Kq_Nm_per_rad']:10.2f}\n"
            )
        return out.getvalue()


def _stiffness_cell(k: float | None) -> str:
    """A stiffness [N/m] for the text tables, 9 wide; ``unstable`` where there is none (the
    equilibrium of that case is unstable)."""
    return "unstable".rjust(9) if k is None else f"{k:9.2f}"
