"""The paper's virtual-gymnastics experiment (model.md §7): tables and figures.

At each point of a scene (arm, band anchor N, band stiffness, joint angles), three cases:

* (a) antagonists at their lowest pressure: the least natural stiffness along the band;
* (b) pressures planned so that the stiffness along the band equals the band's stiffness
  (saturating at (a) or (c) when out of reach);
* (c) agonists at the top of the supply range: the most natural stiffness along the band.

:func:`run` returns the tables as data; :func:`write_outputs` writes CSV, JSON and PNG files.
Units: metres, N/m, kPa, N; angles in degrees in the scene file and the tables.
"""

from __future__ import annotations

import csv
import json
from collections.abc import Callable
from pathlib import Path

import numpy as np
from pydantic import ValidationError

from exoserve.errors import AngleOutOfRange, ConfigError, InputError
from exoserve.experiments.gymnastics_report import (
    CASE_LABELS,
    CASES,
    CaseResult,
    PointResult,
    Report,
    Scene,
)
from exoserve.model.config import ExoConfig, load_config, read_toml
from exoserve.planning.planner import Planner
from exoserve.planning.targets import BandTarget
from exoserve.stiffness.exoskeleton import Arm, Exoskeleton
from exoserve.stiffness.statics import push_range

__all__ = [
    "CASES",
    "CASE_LABELS",
    "CaseResult",
    "PointResult",
    "Report",
    "Scene",
    "load_scene",
    "model_comparison",
    "run",
    "write_model_comparison",
    "write_outputs",
]


def load_scene(path: str | Path | None = None, config: ExoConfig | None = None) -> Scene:
    """Load and check a scene file (default: the packaged paper scene).

    Raises:
        ConfigError: naming the field, for a malformed scene or a point outside the
            actuation range of the configured exoskeleton.
    """
    data, source = read_toml(path, "gymnastics.toml")
    try:
        scene = Scene.model_validate(data)
    except ValidationError as exc:
        err = exc.errors(include_url=False, include_input=False)[0]
        loc = ".".join(str(p) for p in err["loc"]) or "<root>"
        raise ConfigError(loc, f"{err['msg']} (in {source})") from None
    cfg = config or load_config()
    for i, q_deg in enumerate(scene.points):
        for j, (v, jc) in enumerate(zip(q_deg, cfg.joints, strict=True)):
            lo, hi = jc.actuation_range_deg
            if not lo - 1e-9 <= v <= hi + 1e-9:
                raise ConfigError(
                    f"points.{i}.{j}",
                    f"{v} deg is outside the actuation range [{lo}, {hi}] deg of {jc.name} (in {source})",
                )
    return scene


def _case(
    arm: Arm, q: np.ndarray, c: np.ndarray, pa, pb, status: str, model: str, force: np.ndarray | None
) -> CaseResult:
    p_min, p_max = arm.joints.p_min, arm.joints.p_max
    pa, pb = np.clip(pa, p_min, p_max), np.clip(pb, p_min, p_max)  # rounding at the supply ends
    forces = arm.joints.forces(q, pa, pb)
    bundle_k = arm.joints.bundle_stiffnesses(q, pa, pb)
    st = arm.stiffness(q, pa, pb, force, model)
    bc, ell = st.cartesian_compliance, st.ellipsoid
    stable = bc is not None and ell is not None  # an unstable equilibrium has no stiffness
    if model == "joints":
        bc_joints = bc
    else:  # the paper's chain at the same pressures: always stable (diag(Kq) > 0)
        bc_joints = arm.stiffness(q, pa, pb, force, "joints").cartesian_compliance
    return CaseResult(
        pressure_a=list(map(float, pa)),
        pressure_b=list(map(float, pb)),
        force_a=forces[:, 0].tolist(),
        force_b=forces[:, 1].tolist(),
        bundle_stiffness_a=bundle_k[:, 0].tolist(),
        bundle_stiffness_b=bundle_k[:, 1].tolist(),
        joint_stiffness=st.joint_stiffness.tolist(),
        along_band=float(1.0 / (c @ bc @ c)) if bc is not None else None,
        ellipsoid_stiffness=ell.stiffness.tolist() if ell is not None else [],
        ellipsoid_axes=ell.axes.tolist() if ell is not None else [],
        status=status if stable else "unstable",
        along_band_joints=float(1.0 / (c @ bc_joints @ c)) if bc_joints is not None else None,
    )


def run(
    scene: Scene,
    config_path: str | Path | None = None,
    table2_point: int | None = None,
    exo: Exoskeleton | None = None,
    stiffness_model: str = "full",
    preload: bool = False,
    progress: Callable[[int, int], None] | None = None,
) -> Report:
    """Run cases (a), (b), (c) at every point of ``scene``; the library form of the command.

    ``stiffness_model``: ``full`` (what the hand feels, the default, as in the service) or
    ``joints`` (the paper's tables); Table 1 carries the joints model's k(b) either way;
    ``preload``: the band pulls with k max(0, l - rest_length) (the scene's rest length), a
    force the device renders, so it enters the torque command and the load stiffness;
    ``progress(done, total)``: called after each point (counts of points)."""
    exo = exo or Exoskeleton(load_config(config_path))
    arm = exo.arm(scene.arm)
    planner = Planner(arm, exo.config.limits, exo.config.planning, stiffness_model=stiffness_model)
    anchor = np.array(scene.anchor)
    if preload and scene.rest_length is None:
        raise InputError("the scene has no rest_length: preload needs one")
    target = BandTarget(anchor, scene.band_stiffness, scene.rest_length if preload else None)
    n = len(scene.points)
    t2 = n // 2 if table2_point is None else table2_point
    if not 0 <= t2 < n:
        raise InputError(f"table 2 point must be in [0, {n - 1}], got {t2}")
    points = []
    for i, q_deg in enumerate(scene.points):
        q = np.radians(q_deg)
        try:
            kin = arm.kinematics(q)
        except AngleOutOfRange as exc:
            raise InputError(f"point {i}: {exc}") from None
        c = target.direction_from(kin.position)
        pr = PointResult(
            i,
            list(q_deg),
            kin.position.tolist(),
            arm.chain.joint_positions(q).tolist(),
            float(np.linalg.norm(anchor - kin.position)),
        )
        pull = target.pull(kin.position)
        tau = kin.gravity if pull is None else kin.gravity + kin.jacobian.T @ pull
        ivs = arm.joints.intervals(q, tau)
        if not all(iv.feasible for iv in ivs):
            raise InputError(f"point {i}: the torque command cannot be held at this pose")
        low = [iv.pressures(iv.p_low) for iv in ivs]
        high = [iv.pressures(iv.p_high) for iv in ivs]
        m = stiffness_model
        pr.cases["a"] = _case(
            arm, q, c, pa=[p[0] for p in low], pb=[p[1] for p in low], status="min", model=m, force=pull
        )
        planned = planner.plan(q, target)
        pr.cases["b"] = _case(
            arm,
            q,
            c,
            pa=planned.pressure_a,
            pb=planned.pressure_b,
            status=planned.status,
            model=m,
            force=pull,
        )
        pr.cases["c"] = _case(
            arm, q, c, pa=[p[0] for p in high], pb=[p[1] for p in high], status="max", model=m, force=pull
        )
        points.append(pr)
        if progress is not None:
            progress(i + 1, n)
    return Report(
        scene=scene,
        joint_names=arm.joint_names,
        points=points,
        table2_point=t2,
        stiffness_model=stiffness_model,
    )


def model_comparison(
    scene: Scene, exo: Exoskeleton, progress: Callable[[int, int], None] | None = None
) -> list[dict]:
    """Table 1's stiffness along the band [N/m] for both stiffness models, without and with the
    band's preload, per point: one row per (model, preload, point), with how far [m] the hand
    can be pushed along the band before the plan's stiffness (case b) is off by more than 5 %
    in the nonlinear statics, or its equilibrium is lost (``push_limit``: ``band``, ``lost`` or
    ``none`` within the search), and the push [m] at which the equilibrium is first lost,
    toward the anchor or away from it (:func:`exoserve.stiffness.statics.push_range`).
    ``progress(done, total)``: called after each row (counts of rows)."""
    rows: list[dict] = []
    preloads = (False, True) if scene.rest_length is not None else (False,)
    total = 2 * len(preloads) * len(scene.points)
    for model in ("joints", "full"):
        for preload in preloads:
            report = run(scene, exo=exo, stiffness_model=model, preload=preload)
            arm = exo.arm(scene.arm)
            target = BandTarget(
                np.array(scene.anchor), scene.band_stiffness, scene.rest_length if preload else None
            )
            for p in report.points:
                b = p.cases["b"]
                q = np.radians(p.q_deg)
                c = target.direction_from(np.array(p.hand))
                push = None
                if b.along_band is not None:
                    pull = target.pull(np.array(p.hand))
                    push = push_range(
                        arm,
                        q,
                        np.array(b.pressure_a),
                        pb=np.array(b.pressure_b),
                        device_force=pull,
                        c=c,
                        stiffness=b.along_band,
                    )
                rows.append(
                    {
                        "model": model,
                        "preload": preload,
                        "point": p.index,
                        **{f"k_{c}_N_per_m": p.cases[c].along_band for c in CASES},
                        "status_b": p.cases["b"].status,
                        # how far [m] the hand can be pushed along the band (case b) before the
                        # secant stiffness of the nonlinear statics leaves +-5 % of k(b), or
                        # the equilibrium is lost (push_limit says which)
                        "push_range_m": None if push is None else push.displacement,
                        "push_limit": None if push is None else _push_limit(push),
                        # the first loss of equilibrium, pushing either way
                        "equilibrium_lost_m": None if push is None or push.lost_sign == 0 else push.lost_at,
                        "equilibrium_lost_toward": None
                        if push is None or push.lost_sign == 0
                        else ("anchor" if push.lost_sign > 0 else "away"),
                    }
                )
                if progress is not None:
                    progress(len(rows), total)
    return rows


def _push_limit(push) -> str:
    """What ends a push range: ``lost`` (the equilibrium), ``band`` (the secant stiffness
    leaves it) or ``none`` (neither within the search's limits)."""
    return "lost" if push.lost else "none" if push.limited else "band"


def write_model_comparison(rows: list[dict], out_dir: str | Path) -> Path:
    """Write :func:`model_comparison`'s rows as table1_models.csv into out_dir (stiffness in
    N/m, push range in m; empty cells where a case is unstable)."""
    path = Path(out_dir) / "table1_models.csv"
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="", encoding="utf-8") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    return path


def write_outputs(report: Report, out_dir: str | Path, figures: bool = True) -> list[Path]:
    """Write table1.csv, table2.csv, gymnastics.json and (figures) the two PNGs into out_dir."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, rows in (("table1.csv", report.table1()), ("table2.csv", report.table2())):
        path = out / name
        with path.open("w", newline="", encoding="utf-8") as f:
            writer = csv.DictWriter(f, fieldnames=list(rows[0]))
            writer.writeheader()
            writer.writerows(rows)
        paths.append(path)
    path = out / "gymnastics.json"
    path.write_text(json.dumps(report.to_json(), indent=2), encoding="utf-8")
    paths.append(path)
    stable = all(c.along_band is not None for p in report.points for c in p.cases.values())
    if figures and stable:  # an unstable case has no ellipsoid to draw
        from exoserve.experiments.gymnastics_figures import draw_along_band, draw_figure7

        paths.append(draw_figure7(report, out / "figure7.png"))
        paths.append(draw_along_band(report, out / "stiffness_along_band.png"))
    return paths
