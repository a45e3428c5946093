"""Calibration (exoserve/calibration): synthetic data from known parameters with noise, written
out from the muscle and joint laws here (not the library's), fitted back."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from exoserve.calibration import joint as cal_joint
from exoserve.calibration import muscle as cal_muscle
from exoserve.calibration import report
from exoserve.calibration.data import CalibrationDataError, parse_rows
from exoserve.model.config import load_config
from exoserve.stiffness.exoskeleton import Exoskeleton

CFG = load_config()
TRUE_MUSCLE = {"kappa0": 1250.0, "kappa1": 47.0, "max_contraction": 0.091}
TRUE_JOINT = {"pulley_radius": 0.031, "qmin_deg": 2.0, "qmax_deg": 108.0}
JOINT = "shoulder_flexion"


def muscle_rows(rng, n=60, sigma=2.0, truth=TRUE_MUSCLE, branch=None, muscles=None):
    """Rig rows: pressures 0-600 kPa, contractions 0-80 mm, F = m (k0 + k1 p)(Cmax - C)^2 + noise."""
    p = rng.uniform(0.0, 600.0, n)
    c = rng.uniform(0.0, 0.08, n)
    m = np.ones(n) if muscles is None else np.full(n, muscles)
    f = m * (truth["kappa0"] + truth["kappa1"] * p) * (truth["max_contraction"] - c) ** 2
    f = f + rng.normal(0.0, sigma, n)
    rows = [[f"{a:.6f}", f"{b:.7f}", f"{x:.6f}"] for a, b, x in zip(p, c, f, strict=True)]
    header = ["pressure_kpa", "contraction_m", "force_n"]
    if muscles is not None:
        header.append("muscles")
        rows = [r + [str(muscles)] for r in rows]
    if branch is not None:
        header.append("branch")
        rows = [r + [branch] for r in rows]
    return header, rows


def write_csv(path, header, rows):
    path.write_text(",".join(header) + "\n" + "\n".join(",".join(r) for r in rows) + "\n")
    return path


def joint_rows(rng, n=80, sigma=0.02, friction=0.0, joint=0, truth=TRUE_JOINT, q_deg=(5.0, 105.0)):
    """Torques of a joint (the first by default): Q = r (Fb - Fa) (+ friction x direction) + noise."""
    jc = CFG.joints[joint]
    m = CFG.muscle
    q = np.radians(rng.uniform(*q_deg, n))
    pa, pb = rng.uniform(0, 600, n), rng.uniform(0, 600, n)
    r, qmin, qmax = (
        truth["pulley_radius"],
        math.radians(truth["qmin_deg"]),
        math.radians(truth["qmax_deg"]),
    )
    fa = jc.muscles_a * (m.kappa0 + m.kappa1 * pa) * (m.max_contraction - r * (qmax - q)) ** 2
    fb = jc.muscles_b * (m.kappa0 + m.kappa1 * pb) * (m.max_contraction - r * (q - qmin)) ** 2
    direction = rng.choice([-1.0, 1.0], n)
    torque = r * (fb - fa) + friction * direction + rng.normal(0.0, sigma, n)
    header = ["q_deg", "pa_kpa", "pb_kpa", "torque_nm", "direction"]
    rows = [
        [f"{math.degrees(a):.6f}", f"{b:.4f}", f"{c:.4f}", f"{t:.6f}", f"{int(d)}"]
        for a, b, c, t, d in zip(q, pa, pb, torque, direction, strict=True)
    ]
    return header, rows


def fit_muscle(header, rows, **kw):
    table = cal_muscle.check(parse_rows(rows, header), CFG)
    return cal_muscle.calibrate(table, CFG, **kw)


def test_muscle_fit_recovers_the_parameters_within_its_intervals():
    rng = np.random.default_rng(1)
    cal = fit_muscle(*muscle_rows(rng, n=120))
    for name, truth in TRUE_MUSCLE.items():
        assert abs(cal.fit.value(name) - truth) <= cal.fit.interval(name), name
    assert cal.fit.rms == pytest.approx(2.0, rel=0.25)  # the noise
    assert cal.min_length_ratio == pytest.approx(1 - 0.091 / CFG.muscle.nominal_length, abs=0.01)


@pytest.mark.parametrize("loss", ["linear", "soft_l1"])
def test_muscle_intervals_cover_the_truth_at_their_stated_rate(loss):
    """95 % intervals over 300 seeds (200 for the robust loss, whose covariance is Huber's):
    coverage within the binomial spread of 0.95."""
    hits = {k: 0 for k in TRUE_MUSCLE}
    runs = 300 if loss == "linear" else 200
    for seed in range(runs):
        cal = fit_muscle(*muscle_rows(np.random.default_rng(100 + seed), n=30, sigma=3.0), loss=loss)
        for name, truth in TRUE_MUSCLE.items():
            hits[name] += abs(cal.fit.value(name) - truth) <= cal.fit.interval(name)
    for name, h in hits.items():
        assert 0.91 <= h / runs <= 0.985, (name, h / runs)


def test_bundles_of_several_muscles_give_per_muscle_coefficients():
    rng = np.random.default_rng(2)
    cal = fit_muscle(*muscle_rows(rng, n=60, sigma=10.0, muscles=7))
    assert cal.fit.value("kappa1") == pytest.approx(TRUE_MUSCLE["kappa1"], rel=0.02)


def test_hysteresis_branches_are_fitted_apart_and_their_gap_reported():
    rng = np.random.default_rng(3)
    h1, rising = muscle_rows(rng, n=60, truth={**TRUE_MUSCLE, "kappa1": 45.0}, branch="rising")
    _, falling = muscle_rows(rng, n=60, truth={**TRUE_MUSCLE, "kappa1": 50.0}, branch="falling")
    cal = fit_muscle(h1, rising + falling)
    for name, k1 in (("rising", 45.0), ("falling", 50.0)):
        fit = cal.branches[name]
        assert abs(fit.value("kappa1") - k1) <= fit.interval("kappa1"), name
    assert cal.branches["falling"].value("kappa1") > cal.branches["rising"].value("kappa1")
    mean_gap, top_gap = cal.hysteresis_gap
    assert 1.0 < mean_gap < top_gap
    assert "hysteresis band" in cal.summary()


def test_drop_outliers_is_explicit_and_lists_what_it_dropped():
    rng = np.random.default_rng(4)
    header, rows = muscle_rows(rng, n=60)
    rows[7][2] = str(float(rows[7][2]) + 400.0)  # a mis-read load cell
    kept = fit_muscle(header, rows)
    assert kept.dropped is None and len(kept.table) == 60  # nothing dropped unless asked
    cal = fit_muscle(header, rows, drop_outliers=True)
    assert cal.dropped.lines.tolist() == [9]  # line 9: the header is line 1
    assert "dropped 1 row(s), lines 9" in cal.summary()
    assert abs(cal.fit.value("kappa1") - TRUE_MUSCLE["kappa1"]) <= cal.fit.interval("kappa1")


def spiked_muscle_rows(seed, n=200, share=0.05):
    """Rig rows (noise 1 N) of which ``share`` read a gross error, +50 to +150 N (a load cell's
    spike); returns header, rows and the spiked rows' CSV lines."""
    rng = np.random.default_rng(seed)
    header, rows = muscle_rows(rng, n=n, sigma=1.0)
    spiked = rng.choice(n, int(round(share * n)), replace=False)
    for i in spiked:
        rows[i][2] = f"{float(rows[i][2]) + rng.uniform(50.0, 150.0):.6f}"
    return header, rows, sorted(int(i) + 2 for i in spiked)  # line 1 is the header


@pytest.mark.parametrize("seed", [31, 32, 33])
def test_a_robust_loss_recovers_kappa1_despite_five_percent_gross_outliers(seed):
    """Least squares is pulled far off by 5 % spikes (no --drop-outliers); soft_l1, with its
    default f_scale or a given one, recovers kappa1 within 2 %, keeps every row and names the
    spiked ones."""
    header, rows, spiked = spiked_muscle_rows(seed)
    truth = TRUE_MUSCLE["kappa1"]
    linear = fit_muscle(header, rows)
    assert abs(linear.fit.value("kappa1") / truth - 1) > 0.04  # 4.8-18.8 % at these seeds
    # the hint names every spiked row (and clean rows the pulled fit misses by as much)
    hint = next(x for x in linear.summary().splitlines() if "they pull a least-squares fit" in x)
    assert "--loss soft_l1" in hint
    assert set(spiked) <= {int(x) for x in hint.split("lines ")[1].split(":")[0].split(", ")}
    for f_scale in (None, 1.5):
        robust = fit_muscle(header, rows, loss="soft_l1", f_scale=f_scale)
        assert abs(robust.fit.value("kappa1") / truth - 1) < 0.02, (f_scale, robust.fit.value("kappa1"))
        assert len(robust.table) == len(rows) and robust.fit.loss == "soft_l1"
        assert robust.fit.f_scale_given == (f_scale is not None)
        assert f"weighed less by the soft_l1 loss: lines {', '.join(map(str, spiked))}" in robust.summary()


def test_the_loss_flags_reach_the_fit_and_the_file(tmp_path, capsys):
    from exoserve.calibration.fit import LOSSES
    from exoserve.cli import build_parser, main

    for loss in LOSSES:  # the flag offers every loss of the library
        assert build_parser().parse_args(["calibrate", "muscle", "x.csv", "--loss", loss]).loss == loss
    header, rows, _ = spiked_muscle_rows(34)
    csv = write_csv(tmp_path / "rig.csv", header, rows)
    run = ["calibrate", "muscle", str(csv), "--no-figures", "--out", str(tmp_path / "o")]
    assert main([*run, "--loss", "soft_l1"]) == 0
    assert "loss soft_l1, f_scale" in capsys.readouterr().out
    toml = (tmp_path / "o" / "calibrated.toml").read_text()
    line = next(x for x in toml.splitlines() if x.startswith("kappa1"))
    assert "loss soft_l1 (f_scale" in line
    assert load_config(tmp_path / "o" / "calibrated.toml").muscle.kappa1 == pytest.approx(47.0, rel=0.02)
    assert main([*run, "--f-scale", "2"]) == 2  # a margin without a robust loss: said at once
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--f-scale is the margin of a robust loss" in err
    joint = write_csv(tmp_path / "joint.csv", *joint_rows(np.random.default_rng(35), n=60))
    args = ["calibrate", "joint", str(joint), "--joint", JOINT, "--out", str(tmp_path / "j")]
    assert main([*args, "--loss", "huber", "--f-scale", "0.03"]) == 0
    assert "loss huber, f_scale 0.03 N m (given)" in capsys.readouterr().out


def test_muscle_round_trip_through_the_parameter_file(tmp_path):
    """data -> calibrated.toml -> the service's own forward model reproduces the data."""
    rng = np.random.default_rng(5)
    csv = write_csv(tmp_path / "rig.csv", *muscle_rows(rng, n=80, sigma=2.0))
    text = report.muscle_command(csv, tmp_path / "out", figures=True)
    toml = tmp_path / "out" / "calibrated.toml"
    assert (tmp_path / "out" / "muscle_fit.png").stat().st_size > 10_000
    body = toml.read_text()
    assert body.count("# CALIBRATED 20") == 3 and "sha256" in body and "ASSUMED" in body
    assert "gymnastics Table 1" in text
    exo = Exoskeleton(load_config(toml))
    joint = exo.arm("right").joints.joints[0]
    data = np.loadtxt(csv, delimiter=",", skiprows=1)
    # one muscle of the arm's bundle: the bundle's force divided by its muscle count
    ca = joint.qmax - data[:, 1] / joint.r  # the angle at which bundle a has this contraction
    fa, _ = joint.forces(ca, data[:, 0], data[:, 0])
    per_muscle = np.asarray(fa) / CFG.joints[0].muscles_a
    assert np.sqrt(np.mean((per_muscle - data[:, 2]) ** 2)) < 2.5


def test_joint_fit_recovers_radius_range_and_friction_and_round_trips(tmp_path):
    rng = np.random.default_rng(6)
    csv = write_csv(tmp_path / "joint.csv", *joint_rows(rng, n=120, friction=0.15))
    table = cal_joint.read(csv, CFG, JOINT)
    cal = cal_joint.calibrate(table, CFG, JOINT, friction=True)
    f = cal.fit
    assert abs(f.value("pulley_radius") - TRUE_JOINT["pulley_radius"]) <= f.interval("pulley_radius")
    assert abs(math.degrees(f.value("qmin")) - TRUE_JOINT["qmin_deg"]) <= math.degrees(f.interval("qmin"))
    assert abs(math.degrees(f.value("qmax")) - TRUE_JOINT["qmax_deg"]) <= math.degrees(f.interval("qmax"))
    assert abs(f.value("friction") - 0.15) <= f.interval("friction")
    report.joint_command(csv, JOINT, tmp_path / "out", friction=True)
    exo = Exoskeleton(load_config(tmp_path / "out" / "calibrated.toml"))
    joints = exo.arm("right").joints
    data = np.loadtxt(csv, delimiter=",", skiprows=1)
    q = np.radians(data[:, 0])
    model = np.array(
        [joints.joints[0].torque(a, b, c) for a, b, c in zip(q, data[:, 1], data[:, 2], strict=True)]
    )
    resid = data[:, 3] - model - f.value("friction") * data[:, 4]
    assert np.sqrt(np.mean(resid**2)) < 0.03  # the noise: 0.02 N m


def test_a_fitted_range_outside_the_joint_limits_is_refused_at_once_with_the_limits_to_set(tmp_path, capsys):
    """A sound elbow fit whose range [-2.99, 93.07] deg leaves the limits [0, 150] deg: the
    command says so right after the fit, names the limits to set, and writes nothing; with
    those limits in the base file the same data are written, the fitted range kept."""
    from exoserve.cli import main

    truth = {"pulley_radius": 0.034, "qmin_deg": -2.99, "qmax_deg": 93.07}
    elbow = [j.name for j in CFG.joints].index("elbow_flexion")
    rows = joint_rows(np.random.default_rng(21), n=60, joint=elbow, truth=truth, q_deg=(0.0, 90.0))
    csv = write_csv(tmp_path / "elbow.csv", *rows)
    table = cal_joint.read(csv, CFG, "elbow_flexion")
    with pytest.raises(CalibrationDataError, match=r"qmin -[23]\.\d+ deg lies [23]\.\d+ deg below") as exc:
        cal_joint.calibrate(table, CFG, "elbow_flexion")
    assert "qmax" not in str(exc.value).split("but its")[1]  # the upper end is within its limit

    args = ["calibrate", "joint", str(csv), "--joint", "elbow_flexion", "--out", str(tmp_path / "o")]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "the fit converged" in err, err
    assert "set limits_deg = [-3.1, 150] for elbow_flexion in the base file" in err, err
    assert not (tmp_path / "o" / "calibrated.toml").exists()

    # the advice, followed: the packaged file with the elbow's limits widened
    from exoserve.calibration.params_file import base_text

    text = base_text(None).replace("limits_deg = [0.0, 150.0]", "limits_deg = [-3.1, 150]")
    (tmp_path / "base.toml").write_text(text)
    assert main([*args, "--config", str(tmp_path / "base.toml")]) == 0
    got = load_config(tmp_path / "o" / "calibrated.toml").joints[elbow]
    assert got.limits_deg == (-3.1, 150.0)
    assert got.actuation_range_deg == pytest.approx((-2.99, 93.07), abs=0.05)
    assert got.pulley_radius == pytest.approx(0.034, rel=1e-3)


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda rows: rows[3].__setitem__(0, "nan"), "NaN or Infinity"),
        (lambda rows: rows[3].__setitem__(2, "inf"), "NaN or Infinity"),
        (lambda rows: rows[3].__setitem__(0, "-5"), "is negative"),
        (lambda rows: rows[3].__setitem__(2, "-300"), "a muscle only pulls"),
        (lambda rows: rows[3].__setitem__(1, "0.3"), "beyond what a pneumatic muscle contracts"),
        (lambda rows: rows[3].__setitem__(1, "45"), "mm given as m"),
        (lambda rows: rows[3].__setitem__(0, "abc"), "not a number"),
        (lambda rows: [r.__setitem__(0, f"{float(r[0]) / 100:.4f}") for r in rows], "bar or psi"),
        (lambda rows: [r.__setitem__(0, f"{float(r[0]) / 6.895 / 1.2:.4f}") for r in rows], "bar or psi"),
        (lambda rows: rows.__delitem__(slice(5, None)), "need at least"),
    ],
)
def test_bad_muscle_data_gets_its_error(edit, message):
    header, rows = muscle_rows(np.random.default_rng(7), n=40)
    edit(rows)
    with pytest.raises(CalibrationDataError, match=message):
        fit_muscle(header, rows)


def test_data_that_cannot_determine_the_parameters_are_refused():
    """Every row at one pressure: kappa0 and kappa1 cannot be told apart."""
    header, rows = muscle_rows(np.random.default_rng(8), n=40)
    for r in rows:
        r[0] = "300.0"
    with pytest.raises(CalibrationDataError, match="badly conditioned|do not depend"):
        fit_muscle(header, rows)


def test_bad_joint_data_gets_its_error(tmp_path):
    header, rows = joint_rows(np.random.default_rng(9), n=40)
    bad = [r[:] for r in rows]
    bad[2][0] = "170"
    with pytest.raises(CalibrationDataError, match="outside the joint's limits"):
        cal_joint.check(parse_rows(bad, header), CFG, JOINT)
    rad = [[f"{math.radians(float(r[0])):.6f}"] + r[1:] for r in rows]
    with pytest.raises(CalibrationDataError, match="radians given as degrees"):
        cal_joint.check(parse_rows(rad, header), CFG, JOINT)
    with pytest.raises(CalibrationDataError, match="unknown joint"):
        cal_joint.check(parse_rows(rows, header), CFG, "knee")
    bad = [r[:] for r in rows]
    bad[0][4] = "0"
    with pytest.raises(CalibrationDataError, match="direction must be"):
        cal_joint.check(parse_rows(bad, header), CFG, JOINT)


def test_cli_writes_the_file_and_refuses_bad_data_in_one_line(tmp_path):
    rng = np.random.default_rng(10)
    good = write_csv(tmp_path / "rig.csv", *muscle_rows(rng, n=40))
    run = [sys.executable, "-m", "exoserve.cli", "calibrate", "muscle"]
    ok = subprocess.run(
        [*run, str(good), "--out", str(tmp_path / "o"), "--no-figures"], capture_output=True, text=True
    )
    assert ok.returncode == 0, ok.stderr
    assert "kappa1" in ok.stdout and (tmp_path / "o" / "calibrated.toml").exists()
    header, rows = muscle_rows(rng, n=40)
    rows[0][0] = "nan"
    bad = write_csv(tmp_path / "bad.csv", header, rows)
    res = subprocess.run([*run, str(bad), "--out", str(tmp_path / "b")], capture_output=True, text=True)
    assert res.returncode == 2
    assert res.stderr.count("\n") == 1 and "line 2: pressure_kpa is NaN" in res.stderr
    (tmp_path / "cols.csv").write_text("pressure_kpa,force_n\n1,2\n")
    res = subprocess.run([*run, str(tmp_path / "cols.csv")], capture_output=True, text=True)
    assert res.returncode == 2 and "missing column(s) ['contraction_m']" in res.stderr


def test_arm_fit_recovers_the_pulley_radii_from_the_hand_statics_oracle(tmp_path):
    """Displacements from the hand-written nonlinear statics (tests/test_full_model.py) of an
    arm whose radii differ from the parameter file's; the fit through the stiffness chain
    recovers them within its intervals, and the file round-trips."""
    from exoserve.calibration import arm as cal_arm
    from exoserve.calibration import params_file
    from exoserve.planning.planner import Planner
    from exoserve.planning.targets import DirectionTarget
    from tests.test_full_model import HandStatics

    truth = [0.032, 0.037, 0.033, 0.030]
    names = [j.name for j in CFG.joints]
    changes = [
        params_file.Change(n, "pulley_radius", str(r), "truth") for n, r in zip(names, truth, strict=True)
    ]
    true_toml = tmp_path / "truth.toml"
    params_file.write(true_toml, params_file.apply(params_file.base_text(None), changes, "test truth"))
    exo_true = Exoskeleton(load_config(true_toml))
    oracle = HandStatics(exo_true)
    planner = Planner(exo_true.arm("right"))
    rng = np.random.default_rng(12)
    header = list(cal_arm.ARM_COLUMNS)
    rows = []
    while len(rows) < 24:
        q = np.array([rng.uniform(j.qmin + 0.15, j.qmax - 0.15) for j in planner.joints.joints])
        c = rng.normal(size=3)
        res = planner.plan(q, DirectionTarget(c, float(rng.uniform(60, 200))))
        if res.status != "ok":
            continue
        force = 0.01 * rng.normal(size=3)  # N: a small push (the tangent stiffness)
        xp = oracle.hand(oracle.equilibrium(q, res.pressure_a, res.pressure_b, force))
        xm = oracle.hand(oracle.equilibrium(q, res.pressure_a, res.pressure_b, -force))
        d = 0.5 * (xp - xm) + rng.normal(0.0, 1e-6, 3)  # 1 um of measurement noise
        rows.append(
            [f"{v:.8f}" for v in np.degrees(q)]
            + [f"{v:.6f}" for v in (*res.pressure_a, *res.pressure_b)]
            + [f"{v:.8f}" for v in force]
            + [f"{v:.9f}" for v in d]
        )
    csv = write_csv(tmp_path / "arm.csv", header, rows)
    exo = Exoskeleton(CFG)
    cal = cal_arm.calibrate(cal_arm.read(csv, exo), exo, "right")
    for name, r in zip(names, truth, strict=True):
        key = f"pulley_radius.{name}"
        assert abs(cal.fit.value(key) - r) <= cal.fit.interval(key), (name, cal.fit.value(key), r)
    text = report.arm_command(csv, "right", tmp_path / "out")
    assert "pulley_radius" in text
    got = load_config(tmp_path / "out" / "calibrated.toml")
    assert [j.pulley_radius for j in got.joints] == pytest.approx(truth, rel=0.02)


def documented_chain():
    """The command lines of docs/calibration.md's first code block, split as a shell would."""
    import shlex

    from tests.conftest import ROOT

    text = (ROOT / "docs" / "calibration.md").read_text("utf-8")
    block = text.split("```\n")[1]
    return [shlex.split(line, comments=True) for line in block.splitlines() if line.strip()]


def test_the_documented_chain_runs_on_the_examples_and_its_last_file_keeps_every_fit(
    tmp_path, monkeypatch, capsys
):
    """docs/calibration.md's commands, as written, on a copy of the example data: each step
    reads the file the step before wrote, and the last file holds the muscle step's law, the
    joint step's actuation range and the arm step's radii (the documented winner for the pulley
    radius), which recover the examples' known parameters (docs/calibration/make_examples.py)."""
    import shutil
    from pathlib import Path

    from exoserve.calibration.params_file import notes
    from exoserve.cli import main
    from tests.conftest import ROOT

    shutil.copytree(ROOT / "docs" / "calibration", tmp_path / "docs" / "calibration")
    monkeypatch.chdir(tmp_path)
    steps = documented_chain()
    assert [s[:3] for s in steps[:3]] == [["exoserve", "calibrate", k] for k in ("muscle", "joint", "arm")]
    assert steps[3][:2] == ["exoserve", "serve"] and len(steps) == 4

    def flag(argv, name):
        return argv[argv.index(name) + 1]

    files = [Path(flag(s, "--out")) / "calibrated.toml" for s in steps[:3]]
    for i, argv in enumerate(steps[:3]):
        if i:
            assert Path(flag(argv, "--config")) == files[i - 1], argv  # the file the step before wrote
        assert main(argv[1:]) == 0, capsys.readouterr().err
    arm_report = capsys.readouterr().out
    assert Path(flag(steps[3], "--config")) == files[2]  # the service loads the last file

    muscle, joint, last = (load_config(f) for f in files)
    elbow = [j.name for j in CFG.joints].index("elbow_flexion")
    for key in ("kappa0", "kappa1", "min_length_ratio"):
        assert getattr(last.muscle, key) == getattr(muscle.muscle, key), key
    # the joint fit's range survives the arm step, and is the examples' [3, 92] deg
    assert last.joints[elbow].actuation_range_deg == joint.joints[elbow].actuation_range_deg
    assert joint.joints[elbow].actuation_range_deg == pytest.approx((3.0, 92.0), abs=0.05)
    assert joint.joints[elbow].pulley_radius == pytest.approx(0.033, abs=3e-5)
    # the pulley radius: the arm fit's wins, and names the joint fit's that it replaces
    r_joint = joint.joints[elbow].pulley_radius
    assert last.joints[elbow].pulley_radius != r_joint
    note = notes(files[2].read_text())[("elbow_flexion", "pulley_radius")][1]
    assert f"arm fit; replaces {r_joint:g} +-" in note
    assert f"replaces the joint fit's {r_joint:g} +- " in arm_report
    truth = (0.032, 0.037, 0.033, 0.030)
    assert [j.pulley_radius for j in last.joints] == pytest.approx(truth, abs=1e-4)
    # the radii not fitted by the joint step name no joint fit
    written = notes(files[2].read_text())
    assert [j.name for j in last.joints if "of the joint fit" in written[(j.name, "pulley_radius")][1]] == [
        "elbow_flexion"
    ]
    # a joint fit that the arm fit contradicts is said to disagree
    text = files[1].read_text().replace(f"pulley_radius = {r_joint:g}  #", "pulley_radius = 0.0335  #")
    (tmp_path / "far.toml").write_text(text)
    arm = steps[2][1:]
    arm[arm.index("--config") + 1], arm[arm.index("--out") + 1] = str(tmp_path / "far.toml"), "far"
    assert main(arm) == 0
    assert "replaces the joint fit's 0.0335 +- " in (out := capsys.readouterr().out)
    assert "apart; they disagree: check both data sets" in out
