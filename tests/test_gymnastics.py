"""The virtual-gymnastics experiment: cases (a) <= (b) <= (c), independent bounds, the CLI."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import tomli_w
from matplotlib.image import imread

from exoserve.errors import ConfigError
from exoserve.experiments.gymnastics import Scene, load_scene, run
from exoserve.experiments.gymnastics_figures import DPI, FIGSIZE
from tests.oracles import along, extreme_pressures


@pytest.fixture(scope="module")
def report(exo):
    return run(load_scene(), exo=exo, stiffness_model="joints")


def test_cases_are_ordered_and_b_meets_the_band(report):
    k = report.scene.band_stiffness
    for row in report.table1():
        a, b, c = row["k_a_N_per_m"], row["k_b_N_per_m"], row["k_c_N_per_m"]
        assert a <= b * (1 + 1e-9) and b <= c * (1 + 1e-9)
        if a <= k <= c:
            assert b == pytest.approx(k, rel=1e-6) and row["status_b"] == "ok"
        elif k < a:
            assert b == pytest.approx(a, rel=1e-9) and row["status_b"] == "saturated_low"
        else:
            assert b == pytest.approx(c, rel=1e-9) and row["status_b"] == "saturated_high"


def test_a_and_c_equal_independent_forward_model_values(report, exo):
    arm = exo.arm(report.scene.arm)
    for p in report.points:
        q = np.radians(p.q_deg)
        kin = arm.kinematics(q)
        c = np.array(report.scene.anchor) - kin.position
        c /= np.linalg.norm(c)
        for case in ("a", "c"):
            pa, pb = extreme_pressures(arm, q, kin.gravity, case)
            expected = along(arm.stiffness(q, pa, pb, stiffness_model="joints").cartesian_compliance, c)
            assert p.cases[case].along_band == pytest.approx(expected, rel=1e-9)
        assert p.band_length == pytest.approx(np.linalg.norm(np.array(report.scene.anchor) - kin.position))


def test_table2_is_per_joint_for_three_cases(report):
    rows = report.table2()
    assert len(rows) == 3 * 4 and {r["case"] for r in rows} == {"a", "b", "c"}
    c_rows = [r for r in rows if r["case"] == "c"]
    assert all(max(r["pa_kPa"], r["pb_kPa"]) == pytest.approx(600.0) for r in c_rows)


def test_band_stiffer_than_reachable_saturates_everywhere(exo):
    scene = load_scene().model_copy(update={"band_stiffness": 1e5})
    rep = run(scene, exo=exo)
    assert all(r["status_b"] == "saturated_high" for r in rep.table1())
    assert all(r["k_b_N_per_m"] == pytest.approx(r["k_c_N_per_m"], rel=1e-9) for r in rep.table1())


def _write_scene(path, **over):
    data = load_scene().model_dump()
    data.update(over)
    for key in [k for k, v in over.items() if v is None]:
        data.pop(key)
    path.write_text(tomli_w.dumps(data))
    return path


@pytest.mark.parametrize(
    ("over", "field"),
    [
        ({"anchor": None}, "anchor"),
        ({"band_stiffness": -5.0}, "band_stiffness"),
        ({"points": [[15.0, 10.0, 20.0, 0.0], [40.0, 15.0, 95.0, 10.0]]}, "points.1.2"),
        ({"points": [[15.0, 10.0, 20.0]]}, "points.0"),
        ({"arm": "middle"}, "arm"),
    ],
)
def test_bad_scene_files_name_the_field(tmp_path, over, field):
    path = _write_scene(tmp_path / "scene.toml", **over)
    with pytest.raises(ConfigError) as info:
        load_scene(path)
    assert info.value.field == field
    r = subprocess.run(
        [sys.executable, "-m", "exoserve.cli", "gymnastics", "--scene", str(path)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 2 and field in r.stderr


@pytest.fixture(scope="module")
def default_run(tmp_path_factory) -> tuple[subprocess.CompletedProcess, Path]:
    """``exoserve gymnastics --out DIR`` with every default, run once for the tests that read it
    (about half a minute of planning and push ranges): (the finished process, DIR)."""
    out = tmp_path_factory.mktemp("gymnastics") / "out"
    r = subprocess.run(
        [sys.executable, "-m", "exoserve.cli", "gymnastics", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    return r, out


def test_cli_writes_tables_and_real_figures(default_run):
    r, out = default_run
    assert r.returncode == 0, r.stderr
    assert "Table 1" in r.stdout and "Table 2" in r.stdout
    data = json.loads((out / "gymnastics.json").read_text())
    assert len(data["table1"]) == 4 and len(data["table2"]["rows"]) == 12
    assert (out / "table1.csv").read_text().splitlines()[0].startswith("point,q1_deg")
    assert len((out / "table2.csv").read_text().splitlines()) == 13
    for name, size in (("figure7.png", FIGSIZE), ("stiffness_along_band.png", (8.0, 5.0))):
        img = imread(out / name)
        assert img.shape[:2] == (round(size[1] * DPI), round(size[0] * DPI))
        gray = img[..., :3].mean(axis=2)
        assert gray.std() > 0.02 and (gray < 0.5).mean() > 0.001  # drawn on, not blank


def test_library_call_returns_data(report):
    assert isinstance(report.scene, Scene)
    assert report.to_json()["table1"] == report.table1()
    assert "Table 1" in report.format_tables()


def test_scene_path_runs_through_the_points_in_order():
    scene = load_scene()
    pts = np.radians(np.array(scene.points))
    steps = 10  # per segment
    path = scene.path(steps * (len(pts) - 1) + 1)
    np.testing.assert_allclose(path[::steps], pts, atol=1e-12)
    mid = path[steps // 2]  # halfway along the first segment
    np.testing.assert_allclose(mid, 0.5 * (pts[0] + pts[1]), atol=1e-12)


def test_cli_defaults_to_the_full_model_with_the_papers_as_a_column(default_run, exo):
    """Like the service, ``exoserve gymnastics`` plans with the stiffness the hand feels unless
    told otherwise; Table 1 also gives plan (b) in the paper's joints-only model."""
    r, out = default_run
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith("stiffness model: full;")
    data = json.loads((out / "gymnastics.json").read_text())
    assert data["stiffness_model"] == "full"
    scene = load_scene()
    arm = exo.arm(scene.arm)
    table1 = r.stdout.split("Table 1.")[1].split("Table 2.")[0]
    printed = [line.split() for line in table1.splitlines()[3:] if line.strip()]
    for row, point, shown in zip(data["table1"], data["points"], printed, strict=True):
        q = np.radians(point["q_deg"])
        c = np.array(scene.anchor) - np.array(point["hand"])
        c /= np.linalg.norm(c)
        b = point["cases"]["b"]
        pa, pb = np.array(b["pressure_a"]), np.array(b["pressure_b"])
        felt = along(arm.stiffness(q, pa, pb, stiffness_model="full").cartesian_compliance, c)
        paper = along(arm.stiffness(q, pa, pb, stiffness_model="joints").cartesian_compliance, c)
        assert row["k_b_N_per_m"] == pytest.approx(felt, rel=1e-9)
        assert row["k_b_N_per_m"] == pytest.approx(scene.band_stiffness, rel=1e-6)
        assert row["k_b_joints_N_per_m"] == pytest.approx(paper, rel=1e-9)
        assert abs(paper - felt) > 0.1  # the two models differ at these points
        assert float(shown[9]) == pytest.approx(paper, abs=0.01)


def test_cli_full_model_with_preload_reports_unstable_cases(tmp_path):
    """With the band's preload, case (a) of the full model is unstable at points 1 and 2 (no
    stiffness along the band): the tables say so instead of failing, and the files are written
    (no figures: an unstable case has no ellipsoid to draw)."""
    out = tmp_path / "out"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "exoserve.cli",
            "gymnastics",
            "--stiffness-model",
            "full",
            "--preload",
            "--out",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    table1 = r.stdout.split("Table 1.")[1].split("Table 2.")[0]
    rows = [line.split() for line in table1.splitlines()[3:] if line.strip()]
    assert len(rows) == 4
    data = json.loads((out / "gymnastics.json").read_text())
    for row, want in zip(rows, data["table1"], strict=True):
        got_a = row[6]
        if want["k_a_N_per_m"] is None:
            assert got_a == "unstable"
        else:
            assert float(got_a) == pytest.approx(want["k_a_N_per_m"], abs=0.01)
    assert [w["k_a_N_per_m"] is None for w in data["table1"]] == [False, True, True, False]
    assert (out / "table1.csv").exists() and (out / "table2.csv").exists()
    assert not (out / "figure7.png").exists()
