"""clients/unity is an installable Unity package (UPM): its manifest, its assembly definitions
and a .meta file with a stable, unique GUID for every asset Unity imports."""

from __future__ import annotations

import json
import os
import re
import shutil
from pathlib import Path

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
    assert not list((PACKAGE / "Documentation~").rglob("*.meta"))


def test_the_sample_scene_references_resolve():
    """Samples~/RubberBand/RubberBand.unity (written by hand, not by the Editor): its component
    script is RubberBandHand by the GUID of that script's .meta, every local reference names an
    object of the file, the hierarchy is consistent, every field it sets exists in the script
    (Unity drops unknown ones silently), and it has its render and lighting settings and a
    directional light."""
    folder = PACKAGE / "Samples~" / "RubberBand"
    scene = (folder / "RubberBand.unity").read_text()
    assert scene.startswith("%YAML 1.1\n%TAG !u! tag:unity3d.com,2011:\n")
    objects = {fid: kind for kind, fid in re.findall(r"^--- !u!(\d+) &(\d+)\n", scene, re.M)}
    script_guid = re.search(r"^guid: (\w+)$", (folder / "RubberBandHand.cs.meta").read_text(), re.M).group(1)
    assert re.findall(r"m_Script: \{fileID: 11500000, guid: (\w+), type: 3\}", scene) == [script_guid]
    local = [r for r in re.findall(r"\{fileID: (\d+)\}", scene) if r != "0"]
    assert local and all(r in objects for r in local), set(local) - set(objects)
    blocks = {
        m.group(1): m.group(2)
        for m in re.finditer(r"^--- !u!\d+ &(\d+)\n(.*?)(?=^--- |\Z)", scene, re.M | re.S)
    }
    for fid, body in blocks.items():
        if objects[fid] == "4":  # a Transform: its children name it as their father
            for child in re.findall(r"^  - \{fileID: (\d+)\}$", body, re.M):
                assert f"m_Father: {{fileID: {fid}}}" in blocks[child]
    behaviour = next(body for body in blocks.values() if "m_Script:" in body)
    fields = re.findall(r"^  ([a-z]\w*):", behaviour.split("m_EditorClassIdentifier:")[1], re.M)
    assert len(fields) >= 8
    source = (folder / "RubberBandHand.cs").read_text()
    for name in fields:
        assert re.search(rf"public [\w<>\[\]]+ {name}\b", source), (
            f"the scene sets {name}, which the script lacks"
        )
    # The three Transforms the sample needs are wired.
    for name in ("robotBase", "hand", "anchor"):
        assert re.search(rf"^  {name}: \{{fileID: [1-9]\d*\}}$", behaviour, re.M), name
    # The scene's own settings, as the Editor writes them (fileIDs 1-4), and a light: a flat
    # ambient (no skybox to load), no lightmaps to bake, a directional light that casts shadows
    # and is the scene's sun.
    kinds = {"29": "1", "104": "2", "157": "3", "196": "4"}
    assert all(objects.get(fid) == kind for kind, fid in kinds.items()), objects
    render = blocks["2"]
    assert "m_AmbientMode: 1" in render and "m_SkyboxMaterial: {fileID: 0}" in render
    assert "m_EnableBakedLightmaps: 0" in blocks["3"] and "m_EnableRealtimeLightmaps: 0" in blocks["3"]
    lights = [fid for fid, kind in objects.items() if kind == "108"]
    assert len(lights) == 1, lights
    light = blocks[lights[0]]
    assert "m_Type: 1" in light.split("m_Shape:")[0] and "m_Enabled: 1" in light  # directional, on
    assert re.search(r"m_Shadows:\n    m_Type: [12]", light)  # hard or soft shadows
    owner = re.search(r"m_GameObject: \{fileID: (\d+)\}", light).group(1)
    assert f"- component: {{fileID: {lights[0]}}}" in blocks[owner]
    assert f"m_Sun: {{fileID: {lights[0]}}}" in render


def test_the_json_models_survive_il2cpp_stripping():
    """Json.NET creates the models and their converters by reflection, which the Unity linker
    cannot follow: Runtime/link.xml preserves the runtime assembly (where Unity reads link.xml
    files), and every model, enum converter and id type carries [Preserve] (the linker honours
    any attribute named PreserveAttribute, however the package is installed)."""
    import xml.etree.ElementTree as ET

    runtime = json.loads((PACKAGE / "Runtime" / "Exoserve.Client.asmdef").read_text())
    linker = ET.parse(PACKAGE / "Runtime" / "link.xml").getroot()
    assert linker.tag == "linker"
    kept = {a.get("fullname"): a.get("preserve") for a in linker.findall("assembly")}
    assert kept.get(runtime["name"]) == "all", kept
    assert (PACKAGE / "Runtime" / "link.xml.meta").is_file()
    preserve = (PACKAGE / "Runtime" / "Preserve.cs").read_text()
    assert re.search(r"class PreserveAttribute\s*:\s*Attribute", preserve)
    assert "[assembly: Exoserve.Preserve]" in preserve
    for name in ("Models.cs", "Enums.cs", "MessageId.cs"):
        text = (PACKAGE / "Runtime" / name).read_text()
        types = re.findall(
            r"((?:^    \[[^\n]*\]\n)*)^    public (?:abstract )?(?:class|struct) (\w+)", text, re.M
        )
        assert types, name
        lacking = [t for attributes, t in types if "[Preserve]" not in attributes]
        assert lacking == [], f"{name}: {lacking} lack [Preserve]"


def test_the_readme_says_how_to_allow_plain_http_to_a_lan_host():
    readme = (PACKAGE / "README.md").read_text()
    assert "Allow downloads over HTTP" in readme and "insecureHttpOption" in readme
    assert "Always allowed" in readme and "Insecure connection not allowed" in readme


def _copy_json_net(to: Path) -> Path:
    from tests.mono_env import JSON_NET, find_assembly

    real = find_assembly(JSON_NET)
    if real is None:  # (the C# tests would skip with mono_env's message; CI has it)
        import pytest

        from tests.mono_env import missing_message

        pytest.skip(missing_message("Json.NET (Newtonsoft.Json.dll)"))
    to.mkdir(parents=True, exist_ok=True)
    shutil.copy(real, to / "Newtonsoft.Json.dll")
    return to / "Newtonsoft.Json.dll"


def test_json_net_is_found_where_mono_installs_put_it(tmp_path):
    """tests/mono_env.py finds Json.NET as Mono installs lay it out, not only under Debian's
    /usr/lib/cli: on MONO_PATH, through a pkg-config file, and in the GAC of the prefix the
    ``mono`` on PATH belongs to (Homebrew's layout: <prefix>/bin/mono, <prefix>/lib/mono/gac)."""
    from tests.mono_env import JSON_NET, find_assembly, missing_message

    base = {"PATH": str(tmp_path / "nothing"), "HOME": str(tmp_path / "home")}
    on_path = _copy_json_net(tmp_path / "mono_path")
    assert find_assembly(JSON_NET, {**base, "MONO_PATH": str(on_path.parent)}) == on_path

    pc_dll = _copy_json_net(tmp_path / "pc" / "lib" / "cli" / "Newtonsoft.Json-13.0")
    (tmp_path / "pc" / "newtonsoft-json.pc").write_text(
        f"prefix={tmp_path / 'pc'}\nlibdir=${{prefix}}/lib\n\nName: Newtonsoft.Json\nDescription: x\n"
        "Version: 13.0.3\nLibs: -r:${libdir}/cli/Newtonsoft.Json-13.0/Newtonsoft.Json.dll\n"
    )
    env = {**base, "PATH": os.environ["PATH"], "PKG_CONFIG_PATH": str(tmp_path / "pc")}
    if shutil.which("pkg-config"):
        assert find_assembly(JSON_NET, env) == pc_dll

    brew = tmp_path / "homebrew"
    (brew / "bin").mkdir(parents=True)
    (brew / "bin" / "mono").write_text("#!/bin/sh\n")
    (brew / "bin" / "mono").chmod(0o755)
    gac = _copy_json_net(brew / "lib" / "mono" / "gac" / "Newtonsoft.Json" / "13.0.0.0__30ad4fe6b2a6aeed")
    assert find_assembly(JSON_NET, {**base, "PATH": str(brew / "bin")}) == gac

    explicit = _copy_json_net(tmp_path / "explicit")
    assert find_assembly(JSON_NET, {**base, "EXOSERVE_JSON_NET": str(explicit)}) == explicit
    text = missing_message("Json.NET (Newtonsoft.Json.dll)")
    assert "brew install mono" in text and "Newtonsoft.Json" in text and "MONO_PATH" in text


def test_json_net_is_found_in_nugets_caches_and_loads_from_there(tmp_path):
    """NuGet's caches: where Json.NET is on a Mac whose Mono came from `brew install mono` (no
    Json.NET with it). No Mono on PATH and no known prefix, so that no GAC, lib/cli or
    pkg-config file (this machine's) is found first: then a copy of the real
    Newtonsoft.Json.dll is found in a fake HOME's global cache (~/.nuget/packages/
    newtonsoft.json/<version>/lib/net45/), the highest of two versions (9.0.1 sorts above
    13.0.3 as text); before the one in $NUGET_PACKAGES in `nuget install`'s layout
    (<id>.<version>/). A C# program compiled against the DLL found runs under mono with it."""
    import subprocess

    import pytest

    from tests.mono_env import JSON_NET, find_assembly

    home = tmp_path / "home"
    base = {"PATH": str(tmp_path / "nothing"), "HOME": str(home)}
    assert find_assembly(JSON_NET, base, prefixes=()) is None  # nothing of this machine's leaks in
    cache = home / ".nuget" / "packages" / "newtonsoft.json"
    _copy_json_net(cache / "9.0.1" / "lib" / "net45")
    new = _copy_json_net(cache / "13.0.3" / "lib" / "net45")
    assert find_assembly(JSON_NET, base, prefixes=()) == new
    installed = _copy_json_net(tmp_path / "packages" / "Newtonsoft.Json.12.0.3" / "lib" / "net45")
    env = {**base, "NUGET_PACKAGES": str(tmp_path / "packages")}
    assert find_assembly(JSON_NET, env, prefixes=()) == installed

    mcs, mono = shutil.which("mcs"), shutil.which("mono")
    if not (mcs and mono):
        from tests.mono_env import missing_message

        pytest.skip(missing_message("Mono's compiler and runtime (mcs, mono)"))
    program = tmp_path / "uses_json_net.cs"
    program.write_text(
        "using Newtonsoft.Json;\n"
        "public static class P { public static void Main() {\n"
        "  System.Console.WriteLine(JsonConvert.SerializeObject(new { a = 1 }));\n"
        "  System.Console.WriteLine(typeof(JsonConvert).Assembly.Location);\n"
        "} }\n"
    )
    exe = tmp_path / "out" / "uses_json_net.exe"
    exe.parent.mkdir()
    found = find_assembly(JSON_NET, base, prefixes=())
    assert found is not None
    subprocess.run(
        [mcs, "-nologo", f"-r:{found}", f"-out:{exe}", str(program)],
        check=True,
        capture_output=True,
        timeout=300,
    )
    r = subprocess.run(
        [mono, str(exe)],
        capture_output=True,
        text=True,
        timeout=300,
        env={**os.environ, "MONO_PATH": str(found.parent)},
    )
    assert r.returncode == 0, r.stdout + r.stderr
    assert r.stdout.splitlines() == ['{"a":1}', str(found)], r.stdout


def test_the_unity_test_framework_tests_are_declared_as_unity_expects():
    """Tests/Runtime: an assembly definition that references the runtime, UnityEngine.TestRunner
    and NUnit, compiled only with tests enabled (UNITY_INCLUDE_TESTS); the package does not
    depend on the Unity Test Framework (a project that runs the tests lists the package in
    its manifest's testables and has the framework itself); the tests' folder has .meta files
    (Unity imports it) and Documentation~ has none (Unity hides it)."""
    m = json.loads((PACKAGE / "package.json").read_text())
    assert set(m["dependencies"]) == {"com.unity.nuget.newtonsoft-json"}
    tests = json.loads((PACKAGE / "Tests" / "Runtime" / "Exoserve.Client.Tests.asmdef").read_text())
    assert tests["name"] == "Exoserve.Client.Tests"
    assert {"Exoserve.Client", "UnityEngine.TestRunner"} <= set(tests["references"])
    assert tests["overrideReferences"] is True and "nunit.framework.dll" in tests["precompiledReferences"]
    assert tests["defineConstraints"] == ["UNITY_INCLUDE_TESTS"] and tests["autoReferenced"] is False
    assert (PACKAGE / "Tests" / "Runtime" / "Exoserve.Client.Tests.asmdef.meta").is_file()
    assert (PACKAGE / "Documentation~" / "index.md").is_file()
    assert not list((PACKAGE / "Documentation~").rglob("*.meta"))
    # plain C#: the tests compile outside Unity (no UnityEngine in them)
    for source in (PACKAGE / "Tests" / "Runtime").glob("*.cs"):
        assert "using UnityEngine" not in source.read_text(), source.name


def test_the_unity_test_framework_tests_pass_under_mono(tmp_path):
    """Tests/Runtime's NUnit tests (ramp, slew at MaxRate, staleness, statuses, settings, the
    runtime ellipsoid, the supply range, settings edited live, a broken clock, the stream's
    lifetime and URL, the client's checks, guides) compiled with mcs against Runtime/ and NUnit,
    and run by Tests~/NUnitRunner: every test passes (the runner fails on any failure and on none
    run)."""
    import subprocess

    from tests.conftest import mono_tools
    from tests.mono_env import missing_message, nunit_dll

    mcs, json_dll = mono_tools()
    nunit = nunit_dll()
    if nunit is None:
        import pytest

        pytest.skip(missing_message("NUnit (nunit.framework.dll)"))
    for dll in (json_dll, nunit):
        shutil.copy(dll, tmp_path / Path(dll).name)

    def build(out: str, *args: str) -> None:
        r = subprocess.run(
            [mcs, "-nologo", "-warnaserror+", f"-out:{tmp_path / out}", *args],
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert r.returncode == 0, r.stdout + r.stderr

    refs = [f"-r:{tmp_path / 'Newtonsoft.Json.dll'}", "-r:System.Net.Http.dll"]
    runtime = [str(p) for p in sorted((PACKAGE / "Runtime").glob("*.cs"))]
    build("Exoserve.Client.dll", "-target:library", *refs, *runtime)
    build(
        "Exoserve.Client.Tests.dll",
        "-target:library",
        f"-r:{tmp_path / 'Exoserve.Client.dll'}",
        f"-r:{tmp_path / 'nunit.framework.dll'}",
        *refs,
        *map(str, sorted((PACKAGE / "Tests" / "Runtime").glob("*.cs"))),
    )
    build("runner.exe", str(PACKAGE / "Tests~" / "NUnitRunner" / "Runner.cs"))
    r = subprocess.run(
        ["mono", str(tmp_path / "runner.exe"), str(tmp_path / "Exoserve.Client.Tests.dll")],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=tmp_path,
    )
    assert r.returncode == 0 and " 0 failed" in r.stdout, r.stdout + r.stderr
    assert r.stdout.count("PASS ") >= 15 and "FAIL" not in r.stdout, r.stdout
    fixtures = (
        "RampTests",
        "SlewTests",
        "StalenessTests",
        "StatusTests",
        "SettingsTests",
        "DrawingTests",
        "SupplyRangeTests",
        "LiveSettingsTests",
        "ClockTests",
        "ClockFallbackTests",
        "StreamLifetimeTests",
        "GuidedExerciseTests",
        "RenderingLeadTests",
    )
    for fixture in fixtures:
        assert f"PASS {fixture}." in r.stdout, fixture


def test_the_webgl_stream_s_two_halves_agree_and_the_jslib_is_a_webgl_plugin():
    """Runtime/Plugins/WebGL/ExoserveWebSocket.jslib defines exactly the functions
    Runtime/BrowserWebSocket.cs imports from ``__Internal`` (a name missing on either side
    fails only when a WebGL player links), that C# file is compiled only into WebGL players,
    and the jslib's .meta enables it for WebGL alone (not the Editor, not other players)."""
    jslib = (PACKAGE / "Runtime" / "Plugins" / "WebGL" / "ExoserveWebSocket.jslib").read_text()
    csharp = (PACKAGE / "Runtime" / "BrowserWebSocket.cs").read_text()
    defined = set(re.findall(r"^  (ExoserveWs\w+): function", jslib, re.M))
    imported = set(re.findall(r'\[DllImport\("__Internal"\)\]\s+static extern \w+ (\w+)\(', csharp))
    assert defined == imported and len(imported) == 4, (defined, imported)
    assert "#if UNITY_WEBGL && !UNITY_EDITOR" in csharp.split("namespace")[0]
    assert jslib.rstrip().endswith("mergeInto(LibraryManager.library, ExoserveWebSocketLibrary);")
    meta = (PACKAGE / "Runtime" / "Plugins" / "WebGL" / "ExoserveWebSocket.jslib.meta").read_text()
    platforms = re.findall(r"- first:\n\s+(\w+):.*\n\s+second:\n\s+enabled: (\d)", meta)
    assert dict(platforms) == {"Any": "0", "Editor": "0", "WebGL": "1"}, platforms


def test_the_editor_window_is_an_editor_only_assembly_with_its_menu_item():
    """Editor/: an assembly definition for the Editor alone (never in a player) that references
    the runtime; the window is Window > Exoserve > Test connection and shows ConnectionCheck
    (whose checks tests/test_unity_connection_check.py runs against live services)."""
    editor = json.loads((PACKAGE / "Editor" / "Exoserve.Client.Editor.asmdef").read_text())
    assert editor["includePlatforms"] == ["Editor"] and editor["references"] == ["Exoserve.Client"], editor
    window = (PACKAGE / "Editor" / "ConnectionWindow.cs").read_text()
    assert '[MenuItem("Window/Exoserve/Test connection")]' in window
    assert re.search(r"class ConnectionWindow\s*:\s*EditorWindow", window)
    assert "new ConnectionCheck(" in window and "check.Step()" in window
    runtime = list((PACKAGE / "Runtime").rglob("*.cs"))
    assert runtime and all("UnityEditor" not in p.read_text() for p in runtime)  # players have no Editor
