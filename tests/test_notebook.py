"""The light client's notebook (clients/python/examples/trajectory.ipynb) runs top to bottom
against a live service (the tests' shared one) in a real Jupyter kernel: this test venv's own Python,
through nbclient and ipykernel. It plans the gymnastics trajectory, prints a line per point,
and draws the pressures and the stiffness along the band (an inline PNG)."""

from __future__ import annotations

import json
import os
import re
import sys

import nbformat
from nbclient import NotebookClient

from tests.conftest import ROOT

EXAMPLES = ROOT / "clients" / "python" / "examples"
KERNEL = "exoserve-test"


def _kernel(folder) -> None:
    """A kernel spec named KERNEL in ``folder``/kernels that starts this very interpreter (not
    whichever python3 kernel a machine has installed)."""
    spec = folder / "kernels" / KERNEL
    spec.mkdir(parents=True)
    argv = [sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"]
    spec.joinpath("kernel.json").write_text(
        json.dumps({"argv": argv, "display_name": "exoserve tests", "language": "python"})
    )


def _path() -> list[str]:
    return [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p]


def _text(cell) -> str:
    return "".join(o.get("text", "") for o in cell.get("outputs", []) if o.get("output_type") == "stream")


def test_the_notebook_plots_a_trajectory_planned_by_a_live_service(tmp_path, monkeypatch, server):
    _kernel(tmp_path)
    monkeypatch.setenv("JUPYTER_PATH", str(tmp_path))
    # the client from its source (the service's own environment holds its few dependencies)
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(ROOT / "clients" / "python" / "src"), *_path()]))
    monkeypatch.setenv("MPLBACKEND", "module://matplotlib_inline.backend_inline")
    nb = nbformat.read(EXAMPLES / "trajectory.ipynb", as_version=4)
    assert all(not c.get("outputs") for c in nb.cells if c.cell_type == "code"), "commit it without outputs"
    url = server  # the tests' shared service
    monkeypatch.setenv("EXOSERVE_URL", url)
    NotebookClient(
        nb, kernel_name=KERNEL, timeout=300, resources={"metadata": {"path": str(EXAMPLES)}}
    ).execute()  # a cell that raises fails here (CellExecutionError), naming the cell
    code = [c for c in nb.cells if c.cell_type == "code"]
    text = "\n".join(_text(c) for c in code)
    assert f"{url} ok" in text, text
    assert "16 postures, arm right" in text and "planned 16 of 16 points" in text, text
    rows = re.findall(r"^\s*(\d+)\s+(\w+)\s+([\d.]+)\s", text, flags=re.M)
    assert [int(i) for i, _, _ in rows] == list(range(16)), text
    assert rows[0][1:] == ("ok", "100.00"), text  # the first point is met exactly
    assert {s for _, s, _ in rows} <= {"ok", "saturated_low", "saturated_high"}, text
    pngs = [o for c in code for o in c.get("outputs", []) if "image/png" in o.get("data", {})]
    assert len(pngs) == 1, [o.get("output_type") for c in code for o in c.get("outputs", [])]
    assert len(pngs[0]["data"]["image/png"]) > 10_000  # base64 of a drawn figure, not an empty one
