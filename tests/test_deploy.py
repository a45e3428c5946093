"""deploy/: the Kubernetes manifests validate against the API's schemas, and two real replicas
behind Debian's nginx, configured by the committed deploy/nginx/exoserve.conf, carry HTTP and
stream traffic (both replicas serve)."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import time

import httpx
import pytest
import yaml
from websockets.sync.client import connect

from tests.conftest import ROOT, free_port, start_server, stop_server

DEPLOY = ROOT / "deploy"
PLAN = {"q": [0.3, 0.9, 0.5, 0.4], "target": {"kind": "direction", "direction": [1, 0, 0], "stiffness": 80}}


@pytest.mark.parametrize("name", ["deployment.yaml", "service.yaml", "hpa.yaml"])
def test_kubernetes_manifests_are_valid(name):
    import kubernetes_validate

    for doc in yaml.safe_load_all((DEPLOY / "k8s" / name).read_text()):
        kubernetes_validate.validate(doc, kubernetes_validate.latest_version(), strict=True)


def test_the_deployment_probes_the_health_endpoint():
    doc = yaml.safe_load((DEPLOY / "k8s" / "deployment.yaml").read_text())
    (container,) = doc["spec"]["template"]["spec"]["containers"]
    for probe in ("readinessProbe", "livenessProbe"):
        assert container[probe]["httpGet"]["path"] == "/v1/health"
    compose = yaml.safe_load((DEPLOY / "compose.yaml").read_text())
    assert compose["services"]["exoserve"]["deploy"]["replicas"] >= 2


def nginx_config(folder, upstreams: list[str], port: int):
    """A whole nginx.conf in ``folder`` around the committed deploy/nginx/exoserve.conf, with
    only its upstream servers (host:port) and its listening port replaced."""
    conf = (DEPLOY / "nginx" / "exoserve.conf").read_text()
    servers = "\n".join(f"    server {u};" for u in upstreams)
    conf = re.sub(r"    server exoserve:8000;.*\n", servers + "\n", conf)
    conf = conf.replace("listen 8000;", f"listen 127.0.0.1:{port};")
    for d in ("logs", "tmp"):
        (folder / d).mkdir(exist_ok=True)
    kinds = ("client_body", "proxy", "fastcgi", "uwsgi", "scgi")
    temps = "".join(f" {kind}_temp_path {folder}/tmp;\n" for kind in kinds)
    main = folder / "nginx.conf"
    main.write_text(
        f"worker_processes 1;\npid {folder}/nginx.pid;\nerror_log {folder}/logs/error.log;\n"
        "events { worker_connections 1024; }\n"
        f"http {{\n access_log off;\n{temps}{conf}\n}}\n"
    )
    return main


def nginx_binary() -> str | None:
    """Debian's nginx, on PATH or in /usr/sbin."""
    return shutil.which("nginx") or ("/usr/sbin/nginx" if shutil.os.path.exists("/usr/sbin/nginx") else None)


def _nginx() -> str:
    found = nginx_binary()
    if not found:
        pytest.skip("nginx is missing: scripts/ensure-nginx installs Debian's")
    return found


def test_two_replicas_behind_nginx_carry_http_and_the_stream(tmp_path):
    nginx = _nginx()
    replicas = [start_server() for _ in range(2)]
    port = free_port()
    main = nginx_config(tmp_path, [url.removeprefix("http://") for _, url in replicas], port)
    proc = subprocess.Popen(
        [nginx, "-p", str(tmp_path), "-c", str(main), "-g", "daemon off;"], stderr=subprocess.PIPE
    )
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 20
        while True:
            try:
                if httpx.get(url + "/v1/health", timeout=2).status_code == 200:
                    break
            except httpx.TransportError:
                pass
            assert proc.poll() is None, proc.stderr.read().decode() if proc.stderr else "nginx exited"
            assert time.monotonic() < deadline, "nginx did not answer"
            time.sleep(0.1)
        with httpx.Client(base_url=url) as c:  # a new connection per request spreads them
            for _ in range(20):
                r = httpx.post(url + "/v1/plan", json=PLAN)
                assert r.status_code == 200 and r.json()["status"] == "ok"
                assert r.headers.get("x-request-id")  # nginx's $request_id reached the service
            traj = c.post("/v1/plan/trajectory", json={"points": [PLAN] * 50, "fields": ["status"]})
            assert traj.status_code == 200 and len(traj.json()["points"]) == 50
        with connect(url.replace("http://", "ws://") + "/v1/plan/stream") as ws:
            for i in range(5):
                ws.send(json.dumps({"id": i, **PLAN}))
                answer = json.loads(ws.recv(timeout=10))
                assert answer["id"] == i and answer["status"] == "ok"
        served = []
        for _, replica in replicas:  # each replica's own metrics: both took plans
            text = httpx.get(replica + "/metrics").text
            served.append(
                sum(
                    float(x)
                    for x in re.findall(r'exoserve_plans_total\{[^}]*source="plan"[^}]*\} (\S+)', text)
                )
            )
        assert all(n > 0 for n in served) and sum(served) == 20, served
    finally:
        proc.terminate()
        proc.wait(timeout=10)
        for p, _ in replicas:
            stop_server(p)
