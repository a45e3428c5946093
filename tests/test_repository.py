"""The repository stands on its own: nothing refers to files outside it, and the wheel carries
its licence and its one version."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import zipfile

from tests.conftest import ROOT

OUTSIDE = re.compile(r"\.\./shared|\.\./\.\./|/work/")


def test_nothing_refers_to_files_outside_the_repository():
    files = subprocess.run(
        ["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True
    ).stdout.split()
    hits = []
    for name in files:
        path = ROOT / name
        if path.suffix in {".png", ".whl", ".gz", ".zip"} or not path.is_file():
            continue
        try:
            text = path.read_text("utf-8")
        except UnicodeDecodeError:
            continue
        for i, line in enumerate(text.splitlines(), 1):
            if OUTSIDE.search(line) and name != "tests/test_repository.py":
                hits.append(f"{name}:{i}: {line.strip()[:100]}")
    assert hits == []


def test_the_wheel_has_the_licence_and_one_version(tmp_path):
    from exoserve import __version__

    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "--no-deps",
            "--quiet",
            "--disable-pip-version-check",
            "-w",
            str(tmp_path),
            str(ROOT),
        ],
        check=True,
        timeout=300,
    )
    (wheel,) = tmp_path.glob("exoserve-*.whl")
    assert wheel.name.startswith(f"exoserve-{__version__}-")
    with zipfile.ZipFile(wheel) as z:
        names = z.namelist()
        assert any(n.endswith("licenses/LICENSE") or n.endswith("/LICENSE") for n in names), names
        meta = z.read(next(n for n in names if n.endswith("METADATA"))).decode()
    assert f"Version: {__version__}" in meta and "Classifier: Typing :: Typed" in meta


def test_figures_without_matplotlib_say_how_to_get_it(monkeypatch):
    """matplotlib is the `figures` extra: without it the commands say what to install."""
    import pytest

    from exoserve.errors import InputError, require_matplotlib

    monkeypatch.setitem(sys.modules, "matplotlib", None)  # as if not installed
    with pytest.raises(InputError, match=r"pip install 'exoserve\[figures\]', or pass --no-figures"):
        require_matplotlib()


def test_the_service_imports_no_matplotlib():
    code = "import sys, exoserve.api.app, exoserve.cli; sys.exit('matplotlib' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code], timeout=120).returncode == 0


def test_the_maths_runs_on_one_blas_thread_unless_told_otherwise():
    """Importing exoserve before NumPy keeps OpenBLAS to one thread (a second only spins on the
    other core for these 3x3-4x8 matrices: see exoserve/__init__.py); a value already in the
    environment wins."""
    probe = (
        "import os, exoserve, numpy as np; np.linalg.solve(np.eye(64), np.ones(64)); "
        "print(os.environ['OPENBLAS_NUM_THREADS'], len(os.listdir('/proc/self/task')))"
    )
    env = {k: v for k, v in os.environ.items() if not k.endswith("_NUM_THREADS")}
    out = subprocess.run([sys.executable, "-c", probe], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["1", "1"]
    env["OPENBLAS_NUM_THREADS"] = "2"
    out = subprocess.run([sys.executable, "-c", probe], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["2", "2"]  # the caller's choice, and it is real: two threads
