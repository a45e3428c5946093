"""How much the wearer's arm changes the stiffness the hand feels at the gymnastics points.

At each point of a scene, against the empty exo (both in the ``full`` model, what the hand feels):

* **same pressures**: the empty exo's band plan (case b) evaluated with the wearer in the model,
  :math:`K = \\mathrm{diag}(K_q) + H_{exo} + s\\,H_{w}` (``support`` s of the arm's weight:
  gravity's Hessian). This is the tangent stiffness at q; at these pressures the muscles no
  longer hold the arm there (their torque is the empty exo's), so it is what a planner that
  ignores the wearer would render at the instant the arm is at q.
* **planned with the wearer**: the band plan of the exo with the wearer (its torque command
  carries s of the arm's weight): the stiffness along the band is the band's again where the
  muscles can reach it, at other pressures.

Units: N/m, kPa; angles in degrees in the scene.
"""

from __future__ import annotations

import numpy as np

from exoserve.experiments.gymnastics import run
from exoserve.experiments.gymnastics_report import Scene
from exoserve.model.config import ExoConfig, WearerConfig
from exoserve.planning.targets import BandTarget
from exoserve.stiffness.exoskeleton import Exoskeleton


def wearer_stiffness(
    scene: Scene, config: ExoConfig, wearer: WearerConfig, preload: bool = False
) -> list[dict]:
    """One row per point: the felt stiffness [N/m] along the band and the Cartesian stiffness'
    diagonal (x, y, z, robot frame) of the empty exo's plan, the same at its pressures with
    the wearer, and of the plan with the wearer; the total pressures [kPa] of both plans and
    the statuses."""
    empty, worn = Exoskeleton(config), Exoskeleton(config, wearer)
    rep0 = run(scene, exo=empty, preload=preload)
    rep1 = run(scene, exo=worn, preload=preload)
    anchor = np.array(scene.anchor)
    target = BandTarget(anchor, scene.band_stiffness, scene.rest_length if preload else None)
    arm0, arm1 = empty.arm(scene.arm), worn.arm(scene.arm)
    rows = []
    for p0, p1 in zip(rep0.points, rep1.points, strict=True):
        q = np.radians(p0.q_deg)
        kin = arm0.chain.kinematics(q)
        c = target.direction_from(kin.position)
        pull = target.pull(kin.position)
        b0, b1 = p0.cases["b"], p1.cases["b"]
        before = arm0.stiffness(q, b0.pressure_a, b0.pressure_b, pull)
        same = arm1.stiffness(q, b0.pressure_a, b0.pressure_b, pull)
        after = arm1.stiffness(q, b1.pressure_a, b1.pressure_b, pull)

        rows.append(
            {
                "point": p0.index,
                "q_deg": list(p0.q_deg),
                "band_N_per_m": scene.band_stiffness,
                "empty_along": _along(before, c),
                "empty_diagonal": _diagonal(before),
                "same_pressures_along": _along(same, c),
                "same_pressures_diagonal": _diagonal(same),
                "planned_along": _along(after, c),
                "planned_diagonal": _diagonal(after),
                "empty_total_kpa": float(sum(b0.pressure_a) + sum(b0.pressure_b)),
                "planned_total_kpa": float(sum(b1.pressure_a) + sum(b1.pressure_b)),
                "status_empty": b0.status,
                "status_planned": b1.status,
                "k_a": (p0.cases["a"].along_band, p1.cases["a"].along_band),
                "k_c": (p0.cases["c"].along_band, p1.cases["c"].along_band),
            }
        )
    return rows


def _along(st, c: np.ndarray) -> float | None:
    """Stiffness [N/m] along the unit direction c; None when unstable."""
    bc = st.cartesian_compliance
    return None if bc is None else float(1.0 / (c @ bc @ c))


def _diagonal(st) -> list[float] | None:
    """The Cartesian stiffness' diagonal [N/m]; None when unstable."""
    return None if st.cartesian_stiffness is None else np.diag(st.cartesian_stiffness).tolist()


def _pct(new: float | None, old: float | None) -> str:
    if new is None or old is None:
        return "unstable".rjust(8)
    return f"{100.0 * (new / old - 1.0):+7.1f}%"


def format_table(rows: list[dict], label: str) -> str:
    """The rows as a text table: stiffness [N/m] and changes [%] against the empty exo."""
    lines = [
        f"Felt stiffness with the wearer {label} against the empty exo (full model, N/m)",
        "same p: the empty exo's band plan with the wearer in the model (its gravity Hessian);",
        "planned: the band plan with the wearer; Kxx/Kyy/Kzz: the Cartesian stiffness' diagonal",
        f"{'pt':>3} {'along empty':>11} {'same p':>8} {'change':>8} {'Kxx':>8} {'Kyy':>8} {'Kzz':>8} "
        f"{'planned':>8} {'sum p empty':>11} {'planned':>8}  k(a) empty->worn  k(c) empty->worn  status",
    ]
    for r in rows:
        e, s = r["empty_diagonal"], r["same_pressures_diagonal"]
        diag = (
            " ".join(_pct(s[i], e[i]) for i in range(3)) if e is not None and s is not None else "-".rjust(26)
        )
        along = r["same_pressures_along"]
        planned = r["planned_along"]
        ka, kc = r["k_a"], r["k_c"]

        def k(v: float | None) -> str:
            return "unstable" if v is None else f"{v:.1f}"

        lines.append(
            f"{r['point']:>3} {r['empty_along']:11.2f} "
            f"{'unstable' if along is None else f'{along:8.2f}'} {_pct(along, r['empty_along'])} {diag} "
            f"{'unstable' if planned is None else f'{planned:8.2f}'} {r['empty_total_kpa']:11.1f} "
            f"{r['planned_total_kpa']:8.1f}  {k(ka[0]):>6}->{k(ka[1]):<8} {k(kc[0]):>6}->{k(kc[1]):<8} "
            f"{r['status_empty']}/{r['status_planned']}"
        )
    return "\n".join(lines)
