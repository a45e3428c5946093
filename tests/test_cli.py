"""The command line's own surface: --version, the help of every command and flag (current, no
"PydanticUndefined", the settings' real defaults), and numbers printed without a negative zero."""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import exoserve
from exoserve import cli
from exoserve.api.settings import ServiceSettings
from exoserve.stiffness.exoskeleton import Exoskeleton


def commands(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    """Every sub-command's parser, nested ones as "config show"."""
    out = {}
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                out[name] = sub
                out.update({f"{name} {k}": v for k, v in commands(sub).items()})
    return out


def summaries(parser: argparse.ArgumentParser) -> dict[str, str | None]:
    """Each sub-command's line in its parent's list of commands."""
    out = {}
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for choice in action._choices_actions:
                out[choice.dest] = choice.help
                out.update(
                    {f"{choice.dest} {k}": v for k, v in summaries(action.choices[choice.dest]).items()}
                )
    return out


def test_version_prints_the_package_version():
    done = subprocess.run(
        [sys.executable, "-m", "exoserve.cli", "--version"], capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 0 and done.stdout == f"exoserve {exoserve.__version__}\n", done


def test_every_command_has_a_summary_and_a_description_and_every_flag_a_help():
    parser = cli.build_parser()
    subs, lines = commands(parser), summaries(parser)
    assert set(subs) >= {
        "serve",
        "pose",
        "gymnastics",
        "view",
        "calibrate",
        "config",
        "config show",
        "openapi",
    }
    assert set(lines) == set(subs)
    for name, sub in subs.items():
        assert lines[name], f"{name}: no line in the list of commands"
        if name != "calibrate":  # calibrate's own help goes with its code, changed apart
            assert sub.description and sub.description.startswith(lines[name]), name
        for action in sub._actions:
            if action.option_strings and action.dest != "help":
                assert action.help, f"exoserve {name} {action.option_strings[0]}: no help"
    # the top-level help and the module's docstring name every command
    top = parser.format_help()
    for name in (n for n in subs if " " not in n):
        assert re.search(rf"^\s+{name}\b", top, re.M), name
        assert name in cli.__doc__, f"cli.py's docstring does not name {name}"
    assert "--version" in top


@pytest.mark.parametrize(
    "name", ["serve", "pose", "gymnastics", "view", "calibrate", "config", "config show", "openapi"]
)
def test_every_help_prints(name, capsys):
    with pytest.raises(SystemExit) as exit_:
        cli.build_parser().parse_args([*name.split(), "--help"])
    assert exit_.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith(f"usage: exoserve {name}") and "PydanticUndefined" not in out


def _help(parser: argparse.ArgumentParser, flag: str) -> str:
    (action,) = [a for a in parser._actions if flag in a.option_strings]
    return action.help


def test_serve_flags_name_their_variable_and_the_settings_defaults():
    serve = commands(cli.build_parser())["serve"]
    text = serve.format_help()
    assert "PydanticUndefined" not in text and "Undefined" not in text
    for name, field in ServiceSettings.model_fields.items():
        flag = "--" + name.replace("_", "-")
        help_text = _help(serve, flag)
        assert f"(EXOSERVE_{name.upper()}" in help_text and help_text.startswith(field.description)
        shown = re.search(r"; default ([^)]+)\)$", help_text)
        value = field.get_default(call_default_factory=True)
        if shown:
            want = ("on" if value else "off") if isinstance(value, bool) else str(value)
            assert shown.group(1) == want, (flag, shown.group(1), want)
        else:  # no default printed: there is none, or the description says it
            assert value in (None, []) or "default" in field.description, flag
    assert "{critical,error,warning,info,debug,trace}" in text  # --log-level's values
    assert "; default" not in _help(serve, "--cors-origins")  # an empty list: no default to show
    assert _help(serve, "--access-log").endswith("default on)")


def test_pose_prints_no_negative_zero(capsys):
    """The left arm abducted 90 deg: its hand's z rounds to -0.0, and q 0 given as -0 is -0.0."""
    q_deg = [-0.0, 90.0, 0.0, 0.0]
    raw = Exoskeleton.default().arm("left").kinematics(np.radians(q_deg))
    values = [*np.radians(q_deg), *raw.position.round(6), *raw.gravity.round(6)]
    assert any(v == 0 and math.copysign(1, v) < 0 for v in values)  # the case arises
    assert cli.main(["pose", "--arm", "left", "--q-deg", *map(str, q_deg)]) == 0
    out = capsys.readouterr().out
    assert "-0.0" not in out
    answer = json.loads(out)
    numbers = answer["q_rad"] + answer["hand_position_m"] + answer["gravity_torque_Nm"]
    assert all(math.copysign(1, v) > 0 for v in numbers if v == 0)
    assert answer["hand_position_m"] == pytest.approx(raw.position, abs=1e-6)
    assert answer["gravity_torque_Nm"] == pytest.approx(raw.gravity, abs=1e-6)


def test_numbers_change_only_a_negative_zero():
    values = [-0.0, 0.0, -1.5, 2.25, -1e-300, 1e300, float("inf")]
    out = cli._numbers(np.array(values))
    assert [math.copysign(1, v) for v in out[:2]] == [1, 1]
    assert out[2:] == values[2:] and all(type(v) is float for v in out)


def _run(*args: str, cwd=None) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "exoserve.cli", *args], capture_output=True, text=True, timeout=300, cwd=cwd
    )


@pytest.mark.parametrize(
    ("args", "said"),
    [
        (("simulate", "--speed", ","), "argument --speed"),
        (("simulate", "--speed", "0.1,abc"), "argument --speed"),
        (("simulate", "--speed", "1e-9"), "[0.01, 10] m/s"),  # it tried to allocate 2.9 TiB
        (("simulate", "--random", "1", "--speed", "100"), "[0.01, 10] m/s"),  # --random took it
        (("simulate", "--valve-ms", "0"), "argument --valve-ms"),  # ZeroDivisionError
        (("simulate", "--valve-ms", "nan"), "argument --valve-ms"),  # LAPACK's errors, then SVD
        (("simulate", "--sweep", "30,1e400"), "argument --sweep"),  # a row at inf ms
        (("simulate", "--random", "1", "--seed", "-1"), "argument --seed"),
        (("view", "--port", "-1"), "argument --port"),  # a thread failed, the command never exited
        # the service's refusal once per point, cut at 800 characters
        (("guide", "path.csv", "--stiffness", "nan", "--direction", "1,0,0"), "--stiffness"),
        (("guide", "path.csv", "--stiffness", "100", "--direction", "1,0"), "--direction"),
        (("pose", "--q-deg", "1000", "0", "0", "0"), "q[0] = 1000 deg"),  # it said 17.4533 rad
        (("simulate", "--seed", "3"), "--random"),  # ignored without --random
        (("simulate", "--guide-stiffness", "150"), "--guide"),  # ignored without --guide
        (("simulate", "--guide", "--sweep", "30"), "drop --sweep"),  # ignored with --guide
    ],
)
def test_a_flag_out_of_range_is_a_usage_error_not_a_traceback(args, said):
    """A hostile CLI user's findings: each was a traceback (or a hang, or a silent run)."""
    out = _run(*args)
    assert out.returncode == 2 and said in out.stderr and "Traceback" not in out.stderr, out.stderr


def test_a_file_that_is_not_utf8_or_an_out_that_cannot_be_written_is_one_line(tmp_path):
    """A parameter or scene file that is not UTF-8, and an --out that cannot be written (a
    missing folder, a directory for a file): exit 2 with one line naming it, no traceback."""
    bad = tmp_path / "bad.toml"
    bad.write_bytes(b"\xff\xfe[robot]\n")
    (tmp_path / "adir").mkdir()
    for args, said in (
        (("config", "show", "--config", str(bad)), "not UTF-8"),
        (("simulate", "--scene", str(bad), "--quiet"), "not UTF-8"),
        # a misspelt name: the packaged scenes are listed (it said "cannot read nope")
        (("simulate", "--scene", "band_strech", "--quiet"), "band_stretch, band_stretch_point1"),
        (("openapi", "--out", str(tmp_path / "no" / "such" / "x.json")), "No such file or directory"),
        (("openapi", "--out", str(tmp_path / "adir")), "Is a directory"),
    ):
        out = _run(*args, cwd=tmp_path)
        assert out.returncode == 2 and said in out.stderr, (args, out.stderr)
        assert "Traceback" not in out.stderr and out.stderr.strip().count("\n") == 0, out.stderr


def test_a_repeated_name_in_a_parameter_file_or_a_calibration_csv_is_refused(tmp_path):
    """A hostile CLI user's findings: two [[joints]] entries of one name were both read (the
    last won, silently), and a calibration CSV with a column twice raised NumPy's broadcast
    error. Each is now one line naming the repeated name, exit 2."""
    twice = tmp_path / "twice.toml"
    entry = '[[joints]]\nname = "elbow_flexion"\n'
    twice.write_text(entry + "\n" + entry + "pulley_radius = 0.05\n")
    out = _run("config", "show", "--config", str(twice))
    assert out.returncode == 2 and "elbow_flexion" in out.stderr, out.stderr
    assert "more than once" in out.stderr, out.stderr
    root = Path(__file__).resolve().parents[1]
    source = (root / "docs" / "calibration" / "muscle_example.csv").read_text().splitlines()
    doubled = tmp_path / "doubled.csv"
    rows = [source[0] + ",pressure_kpa"] + [r + "," + r.split(",")[0] for r in source[1:]]
    doubled.write_text("\n".join(rows) + "\n")
    out = _run("calibrate", "muscle", str(doubled), "--out", str(tmp_path / "cal"))
    assert out.returncode == 2 and "pressure_kpa" in out.stderr, out.stderr
    assert "more than once" in out.stderr and "Traceback" not in out.stderr, out.stderr


def test_random_scenes_refuse_the_flags_they_would_ignore():
    """--random draws its own scenes and valves (a --scene or --valve-ms was ignored)."""
    for flag in (("--scene", "band_stretch"), ("--valve-ms", "5")):
        out = _run("simulate", "--random", "1", *flag)
        assert out.returncode == 2 and flag[0] in out.stderr and "--random" in out.stderr, out.stderr


def test_serve_on_a_port_in_use_is_one_line_before_anything_starts():
    """A hostile CLI user's finding: a busy port, or a host name that does not resolve, was
    JSON log lines and exit 3 after the lanes had started."""
    import socket

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        out = _run("serve", "--port", str(port))
    assert out.returncode == 2 and "already in use" in out.stderr and str(port) in out.stderr, out.stderr
    assert out.stderr.strip().count("\n") == 0, out.stderr
    out = _run("serve", "--host", "no such host", "--port", "0")
    assert out.returncode == 2 and "no such host" in out.stderr, out.stderr


def test_serve_with_a_bad_parameter_file_is_one_line(tmp_path):
    """A hostile CLI user's finding: after the one-line error, the lanes' fork server (already
    started) printed its own traceback in 2 of 3 runs. The file is checked before it starts."""
    bad = tmp_path / "unknown.toml"
    bad.write_text("[robot]\nbogus_key = 1\n")
    for _ in range(3):
        out = _run("serve", "--port", "0", "--config", str(bad))
        assert out.returncode == 2 and "bogus_key" in out.stderr, out.stderr
        assert "Traceback" not in out.stderr and out.stderr.strip().count("\n") == 0, out.stderr


def test_ctrl_c_stops_the_service_without_a_traceback(tmp_path):
    """A hostile CLI user's finding: Ctrl-C (SIGINT to the process group) printed the bulk
    process's KeyboardInterrupt traceback. The worker stops its processes; they ignore it."""
    import signal
    import time

    import httpx

    log = tmp_path / "serve.log"
    with socket_port() as port, open(log, "w") as out:
        proc = subprocess.Popen(
            [sys.executable, "-m", "exoserve.cli", "serve", "--port", str(port)],
            stdout=out,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            try:
                if httpx.get(f"http://127.0.0.1:{port}/v1/health", timeout=2).status_code == 200:
                    break
            except httpx.HTTPError:
                time.sleep(0.2)
        os.killpg(proc.pid, signal.SIGINT)
        proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    time.sleep(1.0)  # (a child's last lines)
    assert "Traceback" not in log.read_text(), log.read_text()[-2000:]


class socket_port:
    """A free TCP port on loopback (found by binding port 0, then let go)."""

    def __enter__(self) -> int:
        import socket

        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            return s.getsockname()[1]

    def __exit__(self, *exc: object) -> None:
        return None


def test_view_with_a_replay_it_cannot_read_is_one_line_before_its_server_starts(tmp_path):
    """A hostile CLI user's finding: a --replay file that is missing, a directory or not a
    trajectory body was a traceback, after the viewer's server had started."""
    pytest.importorskip("viser")
    bad = tmp_path / "bad.json"
    bad.write_text("not json")
    cases = ((tmp_path / "missing.json", "No such file"), (tmp_path, "Is a directory"), (bad, "not a"))
    for replay, said in cases:
        out = _run("view", "--port", "0", "--replay", str(replay))
        assert out.returncode == 2 and said in out.stderr, out.stderr
        assert "Traceback" not in out.stderr and out.stderr.strip().count("\n") == 0, out.stderr
