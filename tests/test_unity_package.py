"""clients/unity is an installable Unity package (UPM): its manifest, its assembly definitions
and a .meta file with a stable, unique GUID for every asset Unity imports."""

from __future__ import annotations

import json
import re

from exoserve import __version__
from tests.conftest import ROOT

PACKAGE = ROOT / "clients" / "unity"


def test_package_json_is_a_upm_manifest():
    m = json.loads((PACKAGE / "package.json").read_text())
    assert re.fullmatch(r"com\.[a-z0-9-]+\.[a-z0-9.-]+", m["name"])
    assert m["version"] == __version__  # in step with the service
    assert re.fullmatch(r"\d{4}\.\d", m["unity"])
    assert "com.unity.nuget.newtonsoft-json" in m["dependencies"]
    for sample in m["samples"]:
        assert sample["path"].startswith("Samples~/") and (PACKAGE / sample["path"]).is_dir()
    for name in ("README.md", "CHANGELOG.md", "LICENSE.md"):
        assert (PACKAGE / name).is_file()


def test_assembly_definitions():
    runtime = json.loads((PACKAGE / "Runtime" / "Exoserve.Client.asmdef").read_text())
    sample = json.loads(
        (PACKAGE / "Samples~" / "RubberBand" / "Exoserve.Samples.RubberBand.asmdef").read_text()
    )
    assert runtime["name"] == "Exoserve.Client" and "Newtonsoft.Json.dll" in runtime["precompiledReferences"]
    assert sample["references"] == ["Exoserve.Client"]
    assert not list((PACKAGE / "Runtime").glob("*Harness*"))  # the console harness is in Tests~/


def test_every_asset_has_a_meta_with_a_stable_unique_guid():
    import importlib.machinery
    import importlib.util

    loader = importlib.machinery.SourceFileLoader("unity_meta", str(ROOT / "scripts" / "unity-meta"))
    spec = importlib.util.spec_from_loader("unity_meta", loader)
    mod = importlib.util.module_from_spec(spec)
    loader.exec_module(mod)
    guids = []
    for asset in mod.assets():
        meta = asset.with_name(asset.name + ".meta")
        assert meta.is_file(), f"{asset.relative_to(PACKAGE)} has no .meta: run scripts/unity-meta"
        text = meta.read_text()
        assert text == mod.meta_text(asset), f"{meta.relative_to(PACKAGE)} is stale: run scripts/unity-meta"
        guids.append(re.search(r"^guid: ([0-9a-f]{32})$", text, re.M).group(1))
    assert len(guids) == len(set(guids)) >= 10
    metas = {p.with_suffix("") for p in PACKAGE.rglob("*.meta")}
    orphans = [p for p in metas if not p.exists()]
    assert orphans == []  # no .meta left behind by a removed asset
    assert not list((PACKAGE / "Tests~").rglob("*.meta"))  # outside Unity's import
