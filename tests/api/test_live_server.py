"""A real `exoserve serve` process on a free loopback port, driven by the Python client."""

from __future__ import annotations

import os
import signal
import sys
import threading
import time

import httpx
import numpy as np
import pytest

from exoserve.client import Client, ServiceError, band, direction, matrix, min_stiffness
from exoserve.model.frames import P_ROBOT_TO_UNITY as P
from tests.conftest import check_band_round_trip, start_server, stop_server

Q = [0.7, 0.26, 0.78, 0.17]
ANCHOR = [0.35, -0.25, -0.75]


def test_client_round_trips_every_endpoint(client):
    assert client.health().status == "ok"
    model = client.model()
    assert [a.name for a in model.arms] == ["right", "left"]
    kin = client.kinematics(Q)
    assert len(kin.jacobian) == 3 and len(kin.jacobian[0]) == 4
    plan, st = check_band_round_trip(client, Q, ANCHOR, 80.0)
    np.testing.assert_allclose(st.joint_torque, kin.gravity_torque, atol=1e-8)
    for target in (
        direction([1, 0, 0], 50.0),
        matrix(np.diag([80.0, 90, 100]).tolist()),
        min_stiffness([[1, 0, 0], [0, 0, 1]], [30.0, 30.0]),
    ):
        assert client.plan(Q, target).status in ("ok", "saturated_low", "saturated_high", "approximate")
    traj = client.plan_trajectory([{"q": Q, "target": band(ANCHOR, 60.0)}] * 5, objective="smooth")
    assert len(traj.points) == 5
    # The unity frame through the client.
    ku = client.kinematics(Q, frame="unity")
    np.testing.assert_allclose(ku.position, P @ np.array(kin.position), atol=1e-15)


def test_full_model_answers_over_a_real_server(client):
    """Both stiffness models, the load term, the band's preload, motion targets and an unstable
    equilibrium, through a live server: each answer says which model gave it."""
    kin = client.kinematics(Q)
    force = [2.0, -5.0, 10.0]
    full = client.plan(Q, band(ANCHOR, 80.0), hand_force=force)
    joints = client.plan(Q, band(ANCHOR, 80.0), hand_force=force, stiffness_model="joints")
    assert (full.stiffness_model, joints.stiffness_model) == ("full", "joints")
    assert full.status == joints.status == "ok" and full.stable
    assert not np.allclose(full.pressure_a, joints.pressure_a)  # gravity and load change the plan
    # The forward model at the full plan's pressures, with the same load, gives 80 N/m back;
    # without the load term it does not.
    st = client.stiffness(Q, full.pressure_a, full.pressure_b, hand_force=force)
    c = np.array(full.direction)
    assert 1.0 / (c @ np.array(st.cartesian_compliance) @ c) == pytest.approx(80.0, rel=1e-9)
    st0 = client.stiffness(Q, full.pressure_a, full.pressure_b)
    assert 1.0 / (c @ np.array(st0.cartesian_compliance) @ c) != pytest.approx(80.0, rel=1e-3)
    assert st.stiffness_model == "full" and st.status == "ok"
    np.testing.assert_allclose(
        np.array(st.joint_space_stiffness),
        np.diag(st.joint_stiffness) + np.array(st.gravity_stiffness) + np.array(st.load_stiffness),
        atol=1e-9,
    )
    # Preload: the band pulls k (l - rest) toward the anchor; that force is in the command.
    pre = client.plan(Q, band(ANCHOR, 80.0, rest_length=0.3))
    x = np.array(kin.position)
    length = float(np.linalg.norm(np.array(ANCHOR) - x))
    expected = 80.0 * (length - 0.3) * (np.array(ANCHOR) - x) / length
    np.testing.assert_allclose(pre.band_force, expected, atol=1e-9)
    np.testing.assert_allclose(
        pre.torque_command, np.array(kin.gravity_torque) + np.array(kin.jacobian).T @ expected, atol=1e-9
    )
    # Motion: c^T Kc c equals the target.
    mot = client.plan(Q, direction([1, 0, 0], 1000.0, along="motion"))
    e = np.array([1.0, 0, 0])
    assert mot.along == "motion" and mot.status == "ok"
    assert e @ np.array(mot.cartesian_stiffness) @ e == pytest.approx(1000.0, rel=1e-6)
    # An unstable equilibrium: the joints-only plan under a strong load (docs/model.md §5b).
    q_u = np.radians([4.2, 33.8, 8.0, 52.6]).tolist()
    load = [3.0, 18.0, -13.3]
    plan_u = client.plan(
        q_u, direction([-0.618, 0.142, -0.774], 23.3), hand_force=load, stiffness_model="joints"
    )
    st_u = client.stiffness(q_u, plan_u.pressure_a, plan_u.pressure_b, hand_force=load)
    assert st_u.status == "unstable" and not st_u.stable and st_u.min_eigenvalue < 0
    assert st_u.cartesian_compliance is None and st_u.ellipsoid is None
    info = client.model()
    assert info.stiffness_models == ["full", "joints"] and {"approximate", "unstable"} <= set(info.statuses)


def test_client_surfaces_the_detail(client):
    with pytest.raises(ServiceError) as info:
        client.plan([0.7, 0.26, 1.7, 0.17], band(ANCHOR, 60.0))
    assert info.value.status_code == 422 and "actuation range" in info.value.detail
    assert client.health().status == "ok"


def test_stream_round_trip_over_a_real_socket(client):
    with client.stream() as s:
        a = s.plan(Q, band(ANCHOR, 60.0))
        assert a.status == "ok" and a.id == 1
        with pytest.raises(ServiceError, match="finite"):
            s.plan([float("inf"), 0, 0, 0], band(ANCHOR, 1.0))  # sent as the token Infinity
        b = s.plan(Q, band(ANCHOR, 70.0))
        assert b.achieved_stiffness == pytest.approx(70.0, rel=1e-6)


def test_bounded_load_no_errors(server):
    """8 concurrent clients x 500 plan requests on loopback: zero errors (bounded, stops itself)."""
    errors: list[str] = []
    done = []
    body = {"q": Q, "target": {"kind": "band", "anchor": ANCHOR, "stiffness": 60.0}}

    def worker(seed: int) -> None:
        rng = np.random.default_rng(seed)
        with httpx.Client(base_url=server, timeout=30) as c:
            for _ in range(500):
                q = [
                    float(rng.uniform(0.1, 1.8)),
                    float(rng.uniform(0.1, 1.8)),
                    float(rng.uniform(0.2, 1.5)),
                    float(rng.uniform(-0.3, 1.2)),
                ]
                r = c.post("/v1/plan", json={**body, "q": q})
                if r.status_code != 200 or r.json()["status"] not in (
                    "ok",
                    "saturated_low",
                    "saturated_high",
                    "infeasible",
                ):
                    errors.append(f"{r.status_code} {r.text[:200]}")
                done.append(1)

    threads = [threading.Thread(target=worker, args=(i,)) for i in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=300)
    assert not any(t.is_alive() for t in threads), "load test did not finish in 300 s"
    assert len(done) == 4000 and errors == [], errors[:3]


def test_serve_with_api_key_and_two_workers():
    proc, url = start_server("--workers", "2", "--api-key", "k3y")
    try:
        assert httpx.get(url + "/v1/health").status_code == 200
        with Client(url) as anonymous:
            with pytest.raises(ServiceError) as info:
                anonymous.model()
            assert info.value.status_code == 401
        with Client(url, api_key="k3y") as c:
            assert c.plan(Q, band(ANCHOR, 60.0)).status == "ok"
    finally:
        stop_server(proc)


def _children(pid: int) -> list[int]:
    """The processes whose parent is ``pid`` (Linux: /proc)."""
    out = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                stat = open(f"/proc/{entry}/stat").read()  # noqa: SIM115
            except OSError:  # it ended meanwhile
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                out.append(int(entry))
    return out


def _workers(proc, count: int, timeout: float = 60.0, besides: frozenset[int] = frozenset()) -> list[int]:
    """Wait until uvicorn's supervisor ``proc`` has ``count`` live children not in ``besides``."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        kids = [k for k in _children(proc.pid) if k not in besides]
        if len(kids) >= count:
            return kids
        time.sleep(0.1)
    raise AssertionError(f"the supervisor has {_children(proc.pid)}, not {count} workers besides {besides}")


def _running(pid: int) -> bool:
    try:
        return open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()[0] != "Z"  # noqa: SIM115
    except OSError:
        return False


def _caught(pid: int) -> int:
    """The bit mask of the signals ``pid`` has handlers for (/proc/PID/status SigCgt)."""
    for line in open(f"/proc/{pid}/status"):  # noqa: SIM115
        if line.startswith("SigCgt:"):
            return int(line.split()[1], 16)
    raise AssertionError("no SigCgt")


@pytest.mark.skipif(sys.platform != "linux", reason="workers are forked on Linux only (/proc)")
def test_two_workers_are_forked_replaced_and_stop_on_sigterm():
    """`--workers 2` forks its workers from the supervisor, which has imported the service
    (each spawned worker imported everything again: seconds more to start). A forked worker
    answers SIGTERM and SIGHUP as a spawned one did, not with the supervisor's handlers; one
    that dies is replaced; SIGTERM stops the supervisor and its workers."""
    proc, url = start_server("--workers", "2")
    try:
        workers = _workers(proc, 2)
        parent_cmd = open(f"/proc/{proc.pid}/cmdline").read()  # noqa: SIM115
        for pid in workers:
            # A spawned worker runs "python -c 'from multiprocessing.spawn import spawn_main ...'".
            assert open(f"/proc/{pid}/cmdline").read() == parent_cmd, "the worker was not forked"  # noqa: SIM115
        # Both serve (uvicorn's server in each has set its SIGTERM and SIGINT handlers); SIGHUP,
        # which the supervisor catches, has its default action in them again.
        deadline = time.monotonic() + 60
        while not all(_caught(pid) & (1 << (signal.SIGTERM - 1)) for pid in workers):
            assert time.monotonic() < deadline, "a worker never set its SIGTERM handler"
            time.sleep(0.1)
        for pid in workers:
            assert not _caught(pid) & (1 << (signal.SIGHUP - 1)), "a worker kept the supervisor's handlers"
        assert _caught(proc.pid) & (1 << (signal.SIGHUP - 1))
        # A worker that dies is replaced by a new fork, and the service answers throughout.
        os.kill(workers[0], signal.SIGKILL)
        new = _workers(proc, 1, besides=frozenset(workers))
        assert open(f"/proc/{new[0]}/cmdline").read() == parent_cmd  # noqa: SIM115
        with Client(url) as c:
            for _ in range(20):
                assert c.plan(Q, band(ANCHOR, 60.0)).status == "ok"
        everyone = [workers[1], new[0]]
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=60) == 0
        deadline = time.monotonic() + 60
        while any(_running(pid) for pid in everyone):
            assert time.monotonic() < deadline, "a worker outlived the supervisor"
            time.sleep(0.1)
    finally:
        stop_server(proc)


def test_serve_refuses_a_bad_config(tmp_path):
    import subprocess
    import sys

    bad = tmp_path / "bad.toml"
    bad.write_text("[muscle]\nkappa1 = -1.0\n")  # a partial file is fine; a bad value is not
    r = subprocess.run(
        [sys.executable, "-m", "exoserve.cli", "serve", "--config", str(bad)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2 and "muscle.kappa1" in r.stderr and "bad.toml" in r.stderr


@pytest.mark.parametrize(
    ("env", "args", "message"),
    [
        (
            {"EXOSERVE_WORKER": "4"},
            [],
            "unknown setting variable EXOSERVE_WORKER (did you mean EXOSERVE_WORKERS?)",
        ),
        ({"EXOSERVE_PORT": "abc"}, [], "port: Input should be a valid integer"),
        ({"EXOSERVE_LOG_LEVEL": "loud"}, [], "log_level: Input should be"),
        ({}, ["--workers", "0"], "workers: Input should be greater than or equal to 1"),
        ({}, ["--viewer", "--workers", "2"], "the viewer runs in one worker"),
    ],
)
def test_serve_refuses_bad_settings_in_one_line(env, args, message):
    import subprocess
    import sys

    res = subprocess.run(
        [sys.executable, "-m", "exoserve.cli", "serve", *args],
        env={**os.environ, **env},
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert res.returncode == 2
    assert res.stderr.startswith("exoserve: error: ") and res.stderr.count("\n") == 1, res.stderr
    assert message in res.stderr


def test_every_setting_is_a_flag_and_a_variable():
    from exoserve.api.settings import ServiceSettings
    from exoserve.cli import build_parser

    serve = build_parser()._subparsers._group_actions[0].choices["serve"]  # noqa: SLF001
    flags = {opt for action in serve._actions for opt in action.option_strings}  # noqa: SLF001
    for name in ServiceSettings.model_fields:
        assert "--" + name.replace("_", "-") in flags, name
        assert f"EXOSERVE_{name.upper()}" in serve.format_help(), name  # the help names the variable
