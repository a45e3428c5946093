"""The parameter file: defaults load, bad values are refused with the field named."""

from __future__ import annotations

import math

import pytest
import tomli_w

from exoserve.errors import ConfigError
from exoserve.model.config import load_config, parse_config


@pytest.fixture()
def data():
    d = load_config().model_dump(mode="python")
    for j in d["joints"]:  # tuples -> lists, as TOML has them
        j["limits_deg"], j["actuation_range_deg"] = (
            list(j["limits_deg"]),
            list(j["actuation_range_deg"]),
        )
    return d


def test_default_values_match_model_md():
    cfg = load_config()
    assert cfg.muscle.max_contraction == pytest.approx(0.0975)
    assert [j.muscles_a for j in cfg.joints] == [7, 7, 7, 7]
    assert cfg.joints[3].actuation_range_rad == pytest.approx((math.radians(-20), math.radians(70)))
    assert cfg.pressure.max_kpa == 600.0


def test_loads_another_file(tmp_path, data):
    data["joints"][0]["pulley_radius"] = 0.030
    path = tmp_path / "lab.toml"
    path.write_text(tomli_w.dumps(data))
    cfg = load_config(path)
    assert cfg.joints[0].pulley_radius == 0.030
    assert cfg.joints[1].pulley_radius == 0.035


@pytest.mark.parametrize(
    ("mutate", "field"),
    [
        (lambda d: d["joints"][2].update(pulley_radius=0.1), "joints.2.pulley_radius"),
        (lambda d: d["joints"][0].update(muscles_b=0), "joints.0.muscles_b"),
        (lambda d: d["joints"][1].update(muscles_a=2.5), "joints.1.muscles_a"),
        (lambda d: d["robot"].update(forearm_mass=-0.4), "robot.forearm_mass"),
        (lambda d: d["robot"].update(upper_arm_length=0.0), "robot.upper_arm_length"),
        (lambda d: d["muscle"].update(min_length_ratio=1.2), "muscle.min_length_ratio"),
        (lambda d: d["muscle"].update(kappa1=float("nan")), "muscle.kappa1"),
        (lambda d: d["joints"][3].update(actuation_range_deg=(30.0, 10.0)), "joints.3"),
        (lambda d: d["joints"][3].update(actuation_range_deg=(-60.0, 10.0)), "joints.3"),
        (lambda d: d["pressure"].update(min_kpa=700.0), "pressure"),
        (lambda d: d["robot"].update(colour="red"), "robot.colour"),
        (lambda d: d.pop("muscle"), "muscle"),
        (lambda d: d["joints"].pop(), "joints"),
        # TOML's booleans for numbers: gravity = true loaded as 1 m/s^2 (a CLI user's finding)
        (lambda d: d["robot"].update(gravity=True), "robot"),
        (lambda d: d["muscle"].update(kappa0=True), "muscle"),
        (lambda d: d["pressure"].update(max_kpa=True), "pressure"),
        (lambda d: d["joints"][0].update(actuation_range_deg=(True, 10.0)), "joints.0"),
    ],
)
def test_bad_values_name_the_field(data, mutate, field):
    mutate(data)
    with pytest.raises(ConfigError) as info:
        parse_config(data, "test.toml")
    assert info.value.field.startswith(field)
    assert str(info.value).startswith(field)
    assert "test.toml" in str(info.value)


def test_pretension_message_says_what_to_fix(data):
    data["joints"][2]["pulley_radius"] = 0.1
    with pytest.raises(ConfigError, match=r"must be below Cmax.*shrink the pulley radius"):
        parse_config(data)


def test_unreadable_and_malformed_files(tmp_path):
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[robot\nname = 1")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(bad)


def test_a_partial_file_overlays_the_defaults(tmp_path):
    path = tmp_path / "lab.toml"
    path.write_text('[muscle]\nkappa1 = 50.0\n\n[[joints]]\nname = "elbow_flexion"\npulley_radius = 0.031\n')
    cfg, default = load_config(path), load_config()
    assert cfg.muscle.kappa1 == 50.0 and cfg.muscle.kappa0 == default.muscle.kappa0
    assert [j.pulley_radius for j in cfg.joints] == [0.035, 0.035, 0.031, 0.035]
    assert cfg.robot == default.robot
    path.write_text('[[joints]]\nname = "knee"\npulley_radius = 0.03\n')
    with pytest.raises(ConfigError, match="no joint 'knee' to change"):
        load_config(path)
    path.write_text("[muscle]\nkappa9 = 1.0\n")
    with pytest.raises(ConfigError, match="muscle.kappa9"):  # still strict: a typo is named
        load_config(path)
