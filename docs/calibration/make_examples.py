"""Write joint_example.csv and arm_example.csv of docs/calibration.md from known parameters.

Run from the repository's root: ``.venv/bin/python docs/calibration/make_examples.py``.

The examples form one chain, each made with the parameters the chain's earlier steps write,
so that every step of docs/calibration.md recovers its own known values:

* muscle_example.csv (kept as it is): the muscle law the muscle step fits from it is the law
  of the two files below (the packaged file with that step's kappa0, kappa1, min_length_ratio);
* joint_example.csv: elbow_flexion's torques [N m] with pulley radius JOINT_TRUTH["pulley_radius"]
  [m], actuation range JOINT_TRUTH["range_deg"] [deg] and a friction band FRICTION_NM [N m],
  noise JOINT_NOISE_NM [N m];
* arm_example.csv: hand displacements [m] under pushes [N] of the right arm with pulley radii
  ARM_TRUTH_M [m] (the elbow's is the joint's) and the elbow's range above, from the
  hand-written nonlinear statics of tests/test_full_model.py (no Pinocchio), noise ARM_NOISE_M [m].
"""

from __future__ import annotations

import math
import sys
import tempfile
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
sys.path.insert(0, str(ROOT))

from exoserve.calibration import arm as cal_arm  # noqa: E402
from exoserve.calibration import params_file, report  # noqa: E402
from exoserve.model.config import load_config  # noqa: E402
from exoserve.planning.planner import Planner  # noqa: E402
from exoserve.planning.targets import DirectionTarget  # noqa: E402
from exoserve.stiffness.exoskeleton import Exoskeleton  # noqa: E402
from tests.test_full_model import HandStatics  # noqa: E402

JOINT = "elbow_flexion"
JOINT_TRUTH = {"pulley_radius": 0.033, "range_deg": (3.0, 92.0)}  # m, deg
FRICTION_NM = 0.12  # N m, the friction band (measured = Q + friction x direction)
JOINT_NOISE_NM = 0.02  # N m, torque sensor noise
JOINT_ROWS = 60
ARM_TRUTH_M = (0.032, 0.037, JOINT_TRUTH["pulley_radius"], 0.030)  # m, J1 ... J4
ARM_PUSH_N = 0.01  # N, standard deviation of each push component (the tangent stiffness)
ARM_NOISE_M = 1e-6  # m, displacement noise
ARM_ROWS = 30
SEED = 2026


def muscle_step(folder: Path) -> Path:
    """The muscle step of the chain on muscle_example.csv: its calibrated.toml."""
    report.muscle_command(HERE / "muscle_example.csv", folder, figures=False)
    return folder / "calibrated.toml"


def truth_file(muscle_toml: Path, path: Path) -> Path:
    """The muscle step's file with the joint and arm truth written in."""
    names = [j.name for j in load_config(muscle_toml).joints]
    lo, hi = JOINT_TRUTH["range_deg"]
    changes = [
        params_file.Change(n, "pulley_radius", f"{r:g}", "example truth")
        for n, r in zip(names, ARM_TRUTH_M, strict=True)
    ]
    changes.append(params_file.Change(JOINT, "actuation_range_deg", f"[{lo:g}, {hi:g}]", "example truth"))
    text = params_file.apply(muscle_toml.read_text("utf-8"), changes, "calibration example truth")
    params_file.write(path, text)
    return path


def joint_rows(cfg, rng: np.random.Generator) -> list[str]:
    """Q = r (Fb - Fa) + friction x direction + noise [N m] at random angles and pressures."""
    jc = next(j for j in cfg.joints if j.name == JOINT)
    m = cfg.muscle
    lo, hi = (math.radians(x) for x in JOINT_TRUTH["range_deg"])
    r = JOINT_TRUTH["pulley_radius"]
    q = np.radians(rng.uniform(5.0, 90.0, JOINT_ROWS))
    pa, pb = rng.uniform(0.0, 600.0, JOINT_ROWS), rng.uniform(0.0, 600.0, JOINT_ROWS)
    fa = jc.muscles_a * (m.kappa0 + m.kappa1 * pa) * (m.max_contraction - r * (hi - q)) ** 2
    fb = jc.muscles_b * (m.kappa0 + m.kappa1 * pb) * (m.max_contraction - r * (q - lo)) ** 2
    direction = rng.choice([-1.0, 1.0], JOINT_ROWS)
    torque = r * (fb - fa) + FRICTION_NM * direction + rng.normal(0.0, JOINT_NOISE_NM, JOINT_ROWS)
    out = ["q_deg,pa_kpa,pb_kpa,torque_nm,direction"]
    for a, b, c, t, d in zip(q, pa, pb, torque, direction, strict=True):
        out.append(f"{math.degrees(a):.6f},{b:.4f},{c:.4f},{t:.6f},{int(d)}")
    return out


def arm_rows(exo: Exoskeleton, rng: np.random.Generator) -> list[str]:
    """Planned poses and pressures; d = (X(+F) - X(-F)) / 2 + noise [m] of the nonlinear statics."""
    oracle = HandStatics(exo)
    planner = Planner(exo.arm("right"))
    out = [",".join(cal_arm.ARM_COLUMNS)]
    while len(out) <= ARM_ROWS:
        q = np.array([rng.uniform(j.qmin + 0.15, j.qmax - 0.15) for j in planner.joints.joints])
        res = planner.plan(q, DirectionTarget(rng.normal(size=3), float(rng.uniform(60, 200))))
        if res.status != "ok":
            continue
        force = ARM_PUSH_N * rng.normal(size=3)
        xp = oracle.hand(oracle.equilibrium(q, res.pressure_a, res.pressure_b, force))
        xm = oracle.hand(oracle.equilibrium(q, res.pressure_a, res.pressure_b, -force))
        d = 0.5 * (xp - xm) + rng.normal(0.0, ARM_NOISE_M, 3)
        cells = [f"{v:.6f}" for v in np.degrees(q)]
        cells += [f"{v:.3f}" for v in (*res.pressure_a, *res.pressure_b)]
        cells += [f"{v:.6f}" for v in force] + [f"{v:.9f}" for v in d]
        out.append(",".join(cells))
    return out


def main() -> None:
    rng = np.random.default_rng(SEED)
    with tempfile.TemporaryDirectory() as tmp:
        truth = truth_file(muscle_step(Path(tmp) / "lab"), Path(tmp) / "truth.toml")
        cfg = load_config(truth)
        (HERE / "joint_example.csv").write_text("\n".join(joint_rows(cfg, rng)) + "\n")
        (HERE / "arm_example.csv").write_text("\n".join(arm_rows(Exoskeleton(cfg), rng)) + "\n")
    print(f"wrote {HERE / 'joint_example.csv'} and {HERE / 'arm_example.csv'}")


if __name__ == "__main__":
    main()
