"""Reproducible installs: the pinned sets of requirements/ (scripts/lock) fit pyproject.toml,
and the image's set (requirements/service.txt) installs alone in a fresh venv as the
Dockerfile installs it (hashes checked, nothing resolved), is slimmed by docker/slim-venv,
serves plans, and carries no viewer: `exoserve view` and `serve --viewer` say what to install."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import time
import tomllib
import venv
from pathlib import Path

import httpx
import pytest
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

from tests.conftest import ROOT, free_port

LOCKS = ROOT / "requirements"


def pins(path: Path) -> dict[str, str]:
    """name -> pinned version of a lock file; every pin must carry hashes."""
    text = path.read_text()
    out = {}
    for block in re.split(r"\n(?=[a-z0-9])", text):
        m = re.match(r"([A-Za-z0-9._-]+)==(\S+)", block)
        if not m:
            continue
        assert "--hash=sha256:" in block, f"{path.name}: {m.group(1)} has no hash"
        out[canonicalize_name(m.group(1))] = m.group(2)
    return out


def project() -> dict:
    return tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]


def requirements(*extras: str) -> list[Requirement]:
    """pyproject.toml's requirements of the service and of these extras (self-references to
    exoserve[...] followed)."""
    meta = project()
    todo, seen, out = list(extras), set(), [Requirement(r) for r in meta["dependencies"]]
    while todo:
        extra = todo.pop()
        if extra in seen:
            continue
        seen.add(extra)
        for text in meta["optional-dependencies"][extra]:
            req = Requirement(text)
            if canonicalize_name(req.name) == "exoserve":
                todo.extend(req.extras)
            else:
                out.append(req)
    return out


@pytest.mark.parametrize(
    "lock, extras",
    [("service.txt", ()), ("dev.txt", ("figures", "viewer")), ("test.txt", ("test",))],
)
def test_each_lock_pins_every_requirement_within_pyproject(lock, extras):
    pinned = pins(LOCKS / lock)
    for req in requirements(*extras):
        name = canonicalize_name(req.name)
        assert name in pinned, f"{lock} lacks {req}: run scripts/lock"
        assert req.specifier.contains(pinned[name], prereleases=True), (
            f"{lock} pins {name}=={pinned[name]}, outside {req.specifier}: run scripts/lock"
        )
    for tool in ("pip", "setuptools", "wheel"):  # the installer and the build backend, pinned too
        assert tool in pinned, f"{lock} lacks {tool} (requirements/build.in)"


def test_the_image_and_a_developer_run_the_versions_the_tests_ran():
    tested = pins(LOCKS / "test.txt")
    for lock in ("service.txt", "dev.txt"):
        for name, version in pins(LOCKS / lock).items():
            assert tested.get(name) == version, f"{lock}: {name}=={version}, test.txt: {tested.get(name)}"
    service = pins(LOCKS / "service.txt")
    for viewer_only in ("viser", "yourdfpy", "trimesh", "matplotlib"):
        assert viewer_only not in service, f"the image would carry {viewer_only}"


def test_the_light_client_pins_websockets_with_the_asyncio_client():
    client = tomllib.loads((ROOT / "clients" / "python" / "pyproject.toml").read_text())["project"]
    ws = next(Requirement(r) for r in client["dependencies"] if r.startswith("websockets"))
    assert not ws.specifier.contains("12.0"), "websockets 12 has no websockets.asyncio (AsyncStream)"


def _env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env["PYTHONDONTWRITEBYTECODE"] = "1"
    return env


@pytest.fixture(scope="module")
def image_venv(tmp_path_factory) -> Path:
    """requirements/service.txt and the project installed into a fresh venv the Dockerfile's
    way (from a copy of what the image's build context holds), then docker/slim-venv."""
    work = tmp_path_factory.mktemp("image")
    src = work / "src"
    src.mkdir()
    for name in ("pyproject.toml", "setup.py", "README.md", "LICENSE"):
        shutil.copy(ROOT / name, src / name)
    shutil.copytree(ROOT / "exoserve", src / "exoserve", ignore=shutil.ignore_patterns("__pycache__", "*.so"))
    env_dir = work / "venv"
    venv.EnvBuilder(with_pip=True).create(env_dir)
    py = str(env_dir / "bin" / "python")
    pip = [py, "-m", "pip", "install", "--quiet", "--disable-pip-version-check", "--no-compile", "--no-deps"]
    run = dict(check=True, timeout=900, env=_env(), cwd=src)
    subprocess.run([*pip, "--require-hashes", "-r", str(LOCKS / "service.txt")], **run)
    subprocess.run([*pip, "--no-build-isolation", "."], **run)
    subprocess.run([py, "-m", "pip", "check"], **run)
    out = subprocess.run(
        ["bash", str(ROOT / "docker" / "slim-venv"), str(env_dir)], capture_output=True, text=True, **run
    )
    assert "slim-venv:" in out.stdout, out.stdout + out.stderr
    return env_dir


def test_the_image_set_has_no_viewer_and_says_what_to_install(image_venv):
    py = str(image_venv / "bin" / "python")
    probe = subprocess.run(
        [py, "-c", "import importlib.util as u; print([m for m in ('viser', 'yourdfpy') if u.find_spec(m)])"],
        capture_output=True,
        text=True,
        env=_env(),
        timeout=60,
    )
    assert probe.stdout.strip() == "[]", probe.stdout + probe.stderr
    for args in (["view"], ["serve", "--viewer", "--port", str(free_port())]):
        r = subprocess.run(
            [str(image_venv / "bin" / "exoserve"), *args],
            capture_output=True,
            text=True,
            env=_env(),
            timeout=120,
        )
        assert r.returncode == 2, (args, r.stdout, r.stderr)
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
        assert "pip install 'exoserve[viewer]'" in lines[0] and "viser" in lines[0], lines[0]


def test_the_slimmed_image_set_serves_a_correct_plan(image_venv):
    probe = (  # the planner's C modules built and kept by docker/slim-venv
        "from exoserve.planning import barrier, kkt_polish, least_change, matrix, stability_margin as s; "
        "print(least_change._native, barrier._native, s._native, s._curves, kkt_polish._native, "
        "matrix._native)"
    )
    native = subprocess.run(
        [str(image_venv / "bin" / "python"), "-c", probe],
        capture_output=True,
        text=True,
        env=_env(),
        timeout=60,
    )
    for module in (
        "_least_change_newton",
        "_bounds_barrier",
        "_reaching_barrier",
        "_margin_curves",
        "_kkt_newton",
    ):
        assert module in native.stdout, native.stdout + native.stderr
    port = free_port()
    proc = subprocess.Popen(
        [str(image_venv / "bin" / "exoserve"), "serve", "--host", "127.0.0.1", "--port", str(port)],
        env=_env(),
        cwd="/",
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 120
        while True:
            assert proc.poll() is None, proc.stdout.read() if proc.stdout else ""
            assert time.monotonic() < deadline, "not healthy in 120 s"
            try:
                if httpx.get(url + "/v1/health", timeout=1).status_code == 200:
                    break
            except httpx.TransportError:
                time.sleep(0.1)
        body = {
            "q": [0.7, 0.26, 0.78, 0.17],
            "target": {"kind": "band", "anchor": [0.35, -0.25, -0.75], "stiffness": 100.0},
        }
        ans = httpx.post(url + "/v1/plan", json=body, timeout=30).json()
        assert ans["status"] == "ok" and abs(ans["achieved_stiffness"] - 100.0) < 1e-6, ans
    finally:
        proc.terminate()
        proc.wait(timeout=30)
