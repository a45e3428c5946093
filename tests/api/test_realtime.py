"""The event loop under the real-time policy where the process may (``realtime_loop``,
exoserve/api/realtime.py): reported honestly, nothing started from the loop inherits it, a loop
over its CPU budget goes back to the normal policy, a process that may not falls back cleanly,
and the answers are the same either way. No test asserts a duration."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import threading
from pathlib import Path

import httpx
import pytest
from prometheus_client.parser import text_string_to_metric_families

from exoserve.api import realtime
from tests.api.lane_procs import children
from tests.conftest import REPRO, start_server, stop_server

ROOT = Path(__file__).resolve().parents[2]
BAND = {
    "q": [0.7, 0.26, 0.78, 0.17],
    "target": {"kind": "band", "anchor": [0.35, -0.25, -0.75], "stiffness": 100.0},
}
# Run as root, but without CAP_SYS_NICE (not even in the bounding set, so not after exec)
NO_SYS_NICE = ("setpriv", "--inh-caps=-sys_nice", "--bounding-set=-sys_nice", "--")


def policy(tid: int = 0) -> int:
    """The scheduling policy of thread ``tid`` (0: the caller), without the reset-on-fork flag."""
    return os.sched_getscheduler(tid) & ~os.SCHED_RESET_ON_FORK


def in_thread(fn):
    """``fn()`` in a thread of its own (so that the test's thread keeps its policy); its result."""
    out: dict = {}

    def run() -> None:
        try:
            out["value"] = fn()
        except BaseException as exc:
            out["error"] = exc

    t = threading.Thread(target=run)
    t.start()
    t.join(timeout=120)
    assert not t.is_alive()
    if "error" in out:
        raise out["error"]
    return out["value"]


def permitted() -> bool:
    """Whether this process may put a thread under SCHED_RR at the loop's priority."""

    def probe() -> bool:
        try:
            os.sched_setscheduler(0, os.SCHED_RR | os.SCHED_RESET_ON_FORK, os.sched_param(realtime.PRIORITY))
        except OSError:
            return False
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        return True

    return in_thread(probe)


needs_permission = pytest.mark.skipif(
    not sys.platform.startswith("linux") or not permitted(),
    reason="this process may not use SCHED_RR (needs root, CAP_SYS_NICE or RLIMIT_RTPRIO)",
)


def test_off_never_tries():
    def run():
        state = realtime.start("off", 0.5)
        return state, policy()

    state, now = in_thread(run)
    assert not state.in_effect and state.policy == "SCHED_OTHER"
    assert "off" in state.reason and "EXOSERVE_REALTIME_LOOP" in state.reason
    assert now == os.SCHED_OTHER


@needs_permission
def test_where_permitted_the_loop_is_raised_and_what_it_starts_is_not():
    def run():
        seen = []
        state = realtime.start("when_permitted", 0.5, seen.append)
        raised = policy()
        thread_policy = in_thread(policy)  # a thread started from the raised one
        child = subprocess.run(
            [sys.executable, "-c", "import os; print(os.sched_getscheduler(0))"],
            capture_output=True,
            text=True,
            check=True,
        )
        state.stop()
        return state, seen, raised, thread_policy, int(child.stdout), policy()

    state, seen, raised, thread_policy, child_policy, after = in_thread(run)
    assert raised == os.SCHED_RR
    assert seen and seen[0] is state
    assert thread_policy == os.SCHED_OTHER  # reset on fork: lane threads, executors
    assert child_policy == os.SCHED_OTHER  # and processes (a new fork server, trajectories)
    assert after == os.SCHED_OTHER and not state.in_effect and state.reason == "stopped"


@needs_permission
def test_a_loop_over_its_cpu_budget_goes_back_to_the_normal_policy_then_up_again():
    changes: list[tuple[bool, int]] = []
    demoted, raised_again = threading.Event(), threading.Event()

    def seen(state: realtime.RealtimeLoop) -> None:
        changes.append((state.in_effect, state.demotions))
        if state.demotions and not state.in_effect:
            demoted.set()
        if state.demotions and state.in_effect:
            raised_again.set()

    def run():
        state = realtime.start("when_permitted", 0.05, seen)
        assert state.in_effect and policy() == os.SCHED_RR
        x = 0
        while not demoted.is_set() and x < 10**9:  # busy: far over 5 % of a core
            x += 1
        after_demotion = policy()
        reason = state.reason
        raised_again.wait(timeout=120)  # idle now: within the budget, raised after the cool-down
        again = policy()
        state.stop()
        return state, after_demotion, reason, again

    state, after_demotion, reason, again = in_thread(run)
    assert demoted.is_set(), changes
    assert after_demotion == os.SCHED_OTHER
    assert "demoted" in reason and "realtime_loop_cpu_share" in reason
    assert raised_again.is_set(), changes
    assert again == os.SCHED_RR
    assert state.demotions >= 1


CHILD = """
import json, os, resource, sys
from exoserve.api import realtime
if sys.argv[1:2] == ["nobody"]:  # after exec (the interpreter may sit where nobody cannot read)
    rtprio = int(sys.argv[2])
    try:
        resource.setrlimit(resource.RLIMIT_RTPRIO, (rtprio, rtprio))
    except ValueError as exc:  # raising a hard limit needs CAP_SYS_RESOURCE
        print(json.dumps({"cannot": str(exc)}))
        sys.exit(0)
    os.setgid(65534)
    os.setuid(65534)
state = realtime.start("when_permitted", 0.5)
print(json.dumps({"in_effect": state.in_effect, "reason": state.reason, "policy": state.policy,
                  "kernel": os.sched_getscheduler(0) & ~os.SCHED_RESET_ON_FORK}))
"""


@pytest.mark.parametrize("how", ["nobody", "without CAP_SYS_NICE"])
def test_where_not_permitted_it_falls_back_and_says_why(how):
    if os.geteuid() != 0:
        pytest.skip("dropping privileges needs root")
    if how == "nobody":
        cmd = [sys.executable, "-c", CHILD, "nobody", "0"]
    else:
        if shutil.which("setpriv") is None:
            pytest.skip("setpriv (util-linux) is not installed")
        cmd = [*NO_SYS_NICE, sys.executable, "-c", CHILD]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    out = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd="/", timeout=120)
    assert out.returncode == 0, out.stderr
    state = json.loads(out.stdout)
    assert state == {
        "in_effect": False,
        "reason": realtime.NOT_PERMITTED.format(priority=realtime.PRIORITY),
        "policy": "SCHED_OTHER",
        "kernel": os.SCHED_OTHER,
    }
    assert "CAP_SYS_NICE" in state["reason"] and "cap_add: [SYS_NICE]" in state["reason"]


# -- on a real server ---------------------------------------------------------------------------
def loop_state(url: str) -> tuple[float, dict]:
    """exoserve_realtime_loop and the labels of exoserve_realtime_loop_state_info."""
    value, labels = None, None
    for fam in text_string_to_metric_families(httpx.get(url + "/metrics", timeout=60).text):
        for s in fam.samples:
            if s.name == "exoserve_realtime_loop":
                value = s.value
            elif s.name == "exoserve_realtime_loop_state_info":
                labels = dict(s.labels)
    assert value is not None and labels is not None
    return value, labels


def descendants(pid: int) -> list[int]:
    out, todo = [], children(pid)
    while todo:
        p = todo.pop()
        out.append(p)
        todo += children(p)
    return out


def threads(pid: int) -> list[int]:
    try:
        return [int(t) for t in os.listdir(f"/proc/{pid}/task")]
    except OSError:
        return []


def answers(url: str) -> list[str]:
    """The answers to a few plans (a generous deadline: every plan finishes)."""
    with httpx.Client(base_url=url, timeout=120) as c:
        out = []
        for body in (BAND, REPRO, {**BAND, "objective": "smooth", "previous": REPRO["previous"]}):
            r = c.post("/v1/plan", json=body)
            assert r.status_code == 200, r.text
            out.append(r.text)
    return out


@pytest.fixture(scope="module")
def raised_server():
    """A server with the default realtime_loop (when_permitted), on a machine that permits it;
    its answers to :func:`answers`."""
    if not sys.platform.startswith("linux") or not permitted():
        pytest.skip("this process may not use SCHED_RR (needs root, CAP_SYS_NICE or RLIMIT_RTPRIO)")
    proc, url = start_server()
    try:
        yield proc, url, answers(url)
    finally:
        stop_server(proc)


def test_a_server_reports_its_loop_raised_and_its_lanes_keep_the_normal_policy(raised_server):
    proc, url, _ = raised_server
    value, labels = loop_state(url)
    assert value == 1.0
    assert labels["setting"] == "when_permitted" and labels["policy"] == "SCHED_RR"
    assert policy(proc.pid) == os.SCHED_RR  # the main thread runs the event loop
    assert os.sched_getparam(proc.pid).sched_priority == realtime.PRIORITY
    raised = {
        (pid, tid): _priority(tid)
        for pid in [proc.pid, *descendants(proc.pid)]
        for tid in threads(pid)
        if _policy_or_none(tid) not in (None, os.SCHED_OTHER)
    }
    # the loop and its one watchdog only: no lane, fork server, trajectory process or thread
    watch = [key for key, prio in raised.items() if prio == realtime.WATCH_PRIORITY]
    assert len(watch) == 1 and watch[0][0] == proc.pid
    assert raised == {(proc.pid, proc.pid): realtime.PRIORITY, watch[0]: realtime.WATCH_PRIORITY}
    assert len(descendants(proc.pid)) >= 3  # fork server, lanes, trajectory processes


def test_with_the_setting_off_the_loop_keeps_the_normal_policy_and_answers_the_same(raised_server):
    off, url = start_server(env={"EXOSERVE_REALTIME_LOOP": "off"})
    try:
        value, labels = loop_state(url)
        assert value == 0.0 and labels["policy"] == "SCHED_OTHER" and "off" in labels["reason"]
        assert labels["setting"] == "off"
        assert policy(off.pid) == os.SCHED_OTHER
        assert answers(url) == raised_server[2]  # the policy changes when, never what
    finally:
        stop_server(off)


def test_a_server_that_may_not_falls_back_serves_and_says_why(raised_server):
    if os.geteuid() != 0 or shutil.which("setpriv") is None:
        pytest.skip("needs root and setpriv (util-linux) to drop CAP_SYS_NICE")
    proc, url = start_server(prefix=NO_SYS_NICE)
    try:
        value, labels = loop_state(url)
        assert value == 0.0 and labels["setting"] == "when_permitted"
        assert labels["policy"] == "SCHED_OTHER" and labels["reason"].startswith("not permitted")
        assert policy(proc.pid) == os.SCHED_OTHER
        assert answers(url) == raised_server[2]
    finally:
        stop_server(proc)


def _priority(tid: int) -> int | None:
    try:
        return os.sched_getparam(tid).sched_priority
    except OSError:
        return None


def _policy_or_none(tid: int) -> int | None:
    try:
        return policy(tid)
    except OSError:  # the thread has ended
        return None
