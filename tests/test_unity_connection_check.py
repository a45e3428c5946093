"""Window > Exoserve > Test connection (clients/unity/Editor/ConnectionWindow.cs) shows
Runtime/ConnectionCheck.cs: here that check, compiled with Mono, runs against live services
(Tests~/ConnectionCheck): one without a key, one with a key given right and wrong, and an address
where nothing listens. The window itself needs the Unity Editor; its assembly definition and
menu path are checked in tests/test_unity_package.py."""

from __future__ import annotations

import shutil
import subprocess

from tests.conftest import ROOT, free_port, mono_tools, start_server, stop_server
from tests.test_unity_sample import _compile

UNITY = ROOT / "clients" / "unity"


def test_the_connection_check_against_live_services(tmp_path):
    mcs, json_dll = mono_tools()
    shutil.copy(json_dll, tmp_path / "Newtonsoft.Json.dll")
    runtime = [str(p) for p in sorted((UNITY / "Runtime").glob("*.cs"))]
    refs = [f"-r:{tmp_path / 'Newtonsoft.Json.dll'}", "-r:System.Net.Http.dll"]
    _compile(mcs, tmp_path / "Exoserve.Client.dll", "-warnaserror+", "-target:library", *refs, *runtime)
    _compile(
        mcs,
        tmp_path / "check.exe",
        "-warnaserror+",
        f"-r:{tmp_path / 'Exoserve.Client.dll'}",
        *refs,
        str(UNITY / "Tests~" / "ConnectionCheck" / "ConnectionChecks.cs"),
    )
    open_proc, open_url = start_server()
    keyed_proc, keyed_url = start_server("--api-key", "the-key")
    try:
        r = subprocess.run(
            [
                "mono",
                str(tmp_path / "check.exe"),
                open_url,
                keyed_url,
                "the-key",
                f"http://127.0.0.1:{free_port()}",
            ],
            capture_output=True,
            text=True,
            timeout=300,
            cwd=tmp_path,
        )
    finally:
        stop_server(open_proc)
        stop_server(keyed_proc)
    assert r.returncode == 0 and "ALL PASSED" in r.stdout, r.stdout + r.stderr
    assert "FAIL " not in r.stdout and r.stdout.count("PASS ") == 6, r.stdout
