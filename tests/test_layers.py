"""The package in layers (docs/architecture.md): the old module names are gone, the planner's table of
tasks, and calls that name their arguments. The import contract itself (layers, no cycles, no
web framework outside exoserve.api) is `lint-imports`, run by scripts/check."""

from __future__ import annotations

import ast
import importlib
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from exoserve.errors import InputError

ROOT = Path(__file__).resolve().parents[1]

MOVED = {
    "config": "model",
    "urdf_builder": "model",
    "robot": "model",
    "muscle": "model",
    "joint": "model",
    "frames": "model",
    "compliance": "stiffness",
    "joint_space": "stiffness",
    "statics": "stiffness",
    "exoskeleton": "stiffness",
    "targets": "planning",
    "plans": "planning",
    "planner": "planning",
    "batch_planner": "planning",
    "least_pressure": "planning",
    "least_pressure_batch": "planning",
    "barrier": "planning",
    "qp": "planning",
    "gymnastics": "experiments",
    "gymnastics_figures": "experiments",
}


@pytest.mark.parametrize("name", sorted(MOVED))
def test_the_old_module_names_are_gone(name):
    """The one-version aliases of the move to sub-packages are removed : an old name fails to
    import (rather than quietly being another module), and the new one is there."""
    with pytest.raises(ModuleNotFoundError):
        importlib.import_module(f"exoserve.{name}")
    assert (
        importlib.import_module(f"exoserve.{MOVED[name]}.{name}").__name__ == f"exoserve.{MOVED[name]}.{name}"
    )


def test_the_split_along_direction_module_is_gone():
    """planning/along_direction.py was split into least_pressure_coupled, least_change and
    stability_margin (one problem each): no shim is left under the old name."""
    with pytest.raises(ModuleNotFoundError):
        importlib.import_module("exoserve.planning.along_direction")
    for name in ("least_pressure_coupled", "least_change", "stability_margin", "small_linalg"):
        assert importlib.import_module(f"exoserve.planning.{name}").__doc__


def test_the_package_top_holds_only_the_layers_and_the_base():
    """No module at the top of exoserve/ but the commands, the client and the base layer."""
    top = sorted(p.stem for p in (ROOT / "exoserve").glob("*.py"))
    assert top == ["__init__", "cli", "client", "deadline", "errors"], top


def test_the_urdf_command_writes_the_urdf():
    command = [sys.executable, "-m", "exoserve.model.urdf_builder"]
    out = subprocess.run(command, capture_output=True, text=True, timeout=120, check=True).stdout
    assert out == (ROOT / "urdf" / "exo.urdf").read_text()


def test_every_target_kind_has_a_task_and_an_unknown_one_is_an_input_error(planner):
    from exoserve.planning import targets
    from exoserve.planning.tasks import TASKS, task_for

    assert set(TASKS) == set(targets.Target.__args__)  # type: ignore[attr-defined]

    class Wider(targets.DirectionTarget):  # a subclass plans as its kind
        pass

    assert task_for(Wider(np.array([0.0, 0.0, 1.0]), 50.0)) is TASKS[targets.DirectionTarget]
    with pytest.raises(InputError, match="unknown target type"):
        planner.plan(np.zeros(4), object())


# The calls allowed more than 5 arguments by position: proxsuite's own ``init`` (not ours to
# name), and the joint interval of each joint in the hot path (a keyword NamedTuple costs 1.4 us
# more, four per plan: "nothing gets slower").
POSITIONAL_ALLOWED = {("exoserve/planning/qp.py", "qp.init"), ("exoserve/model/joint.py", "JointInterval")}


def _calls_with_many_positional_arguments():
    """Calls in the maths, experiments and command modules that pass more than 5 arguments
    by position, but for :data:`POSITIONAL_ALLOWED`."""
    skip = {"api", "viewer", "calibration"}
    found = []
    for path in sorted((ROOT / "exoserve").rglob("*.py")):
        if skip & set(path.relative_to(ROOT / "exoserve").parts):
            continue
        where = path.relative_to(ROOT).as_posix()
        for node in ast.walk(ast.parse(path.read_text("utf-8"))):
            if isinstance(node, ast.Call) and len(node.args) > 5:
                if (where, ast.unparse(node.func)) not in POSITIONAL_ALLOWED:
                    found.append(f"{where}:{node.lineno} {ast.unparse(node.func)}")
    return found


def test_no_call_passes_more_than_five_arguments_by_position():
    assert _calls_with_many_positional_arguments() == []


def test_plan_results_are_built_by_name():
    """PlanResult is built by keyword, never by position, so that a new field cannot shift the
    others; the one ``_make`` is the batch's, over columns keyed by field name."""
    found = []
    for path in sorted((ROOT / "exoserve").rglob("*.py")):
        where = path.relative_to(ROOT).as_posix()
        for node in ast.walk(ast.parse(path.read_text("utf-8"))):
            if isinstance(node, ast.Call):
                name = ast.unparse(node.func)
                if name.endswith("PlanResult") and node.args:
                    found.append(f"{where}:{node.lineno}")
                if name.endswith("PlanResult._make") and where != "exoserve/planning/batch_planner.py":
                    found.append(f"{where}:{node.lineno}")
    assert found == []
