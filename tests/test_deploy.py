"""deploy/, compose.yaml and the Dockerfile run as written.

- The Kubernetes manifests validate strictly against the API's schemas; every container is
  restricted (non-root, read-only root filesystem, no capabilities, seccomp RuntimeDefault,
  no privilege escalation) and its image is tagged with the package version; the probes, the
  grace period, the PodDisruptionBudget, the Ingress and the ConfigMap agree with the service.
- The service starts with exactly the command and environment the compose files give it, with
  and without an API key (a Docker secret), and as the Deployment's pod (the ConfigMap's
  parameter file, the Secret's key), as the user they name on a read-only root filesystem
  (tests/deploy_run.py imitates the container where no engine runs); the image's health check
  passes against it.
- Two real replicas behind Debian's nginx, configured by the committed deploy/nginx/exoserve.conf,
  carry HTTP and stream traffic (both replicas serve)."""

from __future__ import annotations

import copy
import fcntl
import hashlib
import ipaddress
import json
import os
import re
import secrets
import shutil
import ssl
import subprocess
import sys
import time
import warnings
from importlib import resources
from pathlib import Path

import httpx
import pytest
import yaml
from websockets.exceptions import InvalidMessage
from websockets.sync.client import connect

import exoserve
from exoserve.cli import GRACEFUL_SHUTDOWN_S
from tests import deploy_run
from tests.conftest import ROOT, free_port, start_server, stop_server

DEPLOY = ROOT / "deploy"
# The deploy tests lay namespaces, addresses and the container's port 8000 over this machine's:
# on several workers (scripts/test runs pytest-xdist) they take turns, one at a time.
TURNS = Path(os.environ.get("TMPDIR", "/tmp")) / "exoserve-tests-deploy.lock"


@pytest.fixture(autouse=True)
def one_deploy_test_at_a_time():
    """An exclusive lock (flock) on :data:`TURNS` for the test's whole run: a test of this
    module on another worker waits for it (the lock goes when the holder's process ends)."""
    with TURNS.open("a") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


K8S = DEPLOY / "k8s"
PLAN = {"q": [0.3, 0.9, 0.5, 0.4], "target": {"kind": "direction", "direction": [1, 0, 0], "stiffness": 80}}
SHUTDOWN_S = 2.0  # SIGTERM to exit under any load, at most (docs/deploy.md, bench/bench_shutdown.py)


def k8s_docs() -> list[dict]:
    return [d for f in sorted(K8S.glob("*.yaml")) for d in yaml.safe_load_all(f.read_text()) if d]


def k8s(kind: str) -> list[dict]:
    return [d for d in k8s_docs() if d["kind"] == kind]


def deployment() -> dict:
    (dep,) = k8s("Deployment")
    return dep


# -- the manifests ------------------------------------------------------------------------------
@pytest.mark.parametrize("name", sorted(f.name for f in K8S.glob("*.yaml")))
def test_kubernetes_manifests_are_valid(name):
    import kubernetes_validate

    for doc in yaml.safe_load_all((K8S / name).read_text()):
        kubernetes_validate.validate(doc, kubernetes_validate.latest_version(), strict=True)


def test_strict_validation_refuses_a_misspelt_field():
    import kubernetes_validate

    doc = deployment()
    doc["spec"]["template"]["spec"]["containers"][0]["securityContext"]["readOnlyRootFileSystem"] = True
    with pytest.raises(kubernetes_validate.ValidationError):
        kubernetes_validate.validate(doc, kubernetes_validate.latest_version(), strict=True)


def restriction_problems(docs: list[dict]) -> list[str]:
    """What keeps the workloads in ``docs`` from Kubernetes' "restricted" Pod Security Standard
    (as far as they say) or from a versioned image: one line per problem."""
    problems = []
    for doc in docs:
        pod = doc.get("spec", {}).get("template", {}).get("spec")
        if pod is None:
            continue
        where = f"{doc['kind']} {doc['metadata']['name']}"
        psc = pod.get("securityContext") or {}
        for c in pod.get("initContainers", []) + pod["containers"]:
            csc = c.get("securityContext") or {}
            at = f"{where}, container {c['name']}"
            name, _, tag = c["image"].rpartition(":")
            if not name or "/" in tag or tag in ("", "latest"):
                problems.append(f"{at}: image {c['image']!r} has no version tag")
            elif name.rsplit("/", 1)[-1] == "exoserve" and tag != exoserve.__version__:
                problems.append(f"{at}: image tag {tag} is not the package version {exoserve.__version__}")
            if not csc.get("runAsNonRoot", psc.get("runAsNonRoot")):
                problems.append(f"{at}: runAsNonRoot is not true")
            if csc.get("runAsUser", psc.get("runAsUser")) == 0:
                problems.append(f"{at}: runs as uid 0")
            if csc.get("allowPrivilegeEscalation") is not False:
                problems.append(f"{at}: allowPrivilegeEscalation is not false")
            if csc.get("privileged"):
                problems.append(f"{at}: privileged")
            if csc.get("readOnlyRootFilesystem") is not True:
                problems.append(f"{at}: readOnlyRootFilesystem is not true")
            caps = csc.get("capabilities") or {}
            if caps.get("drop") != ["ALL"] or caps.get("add"):
                problems.append(f"{at}: capabilities are not drop [ALL] with none added")
            seccomp = (csc.get("seccompProfile") or psc.get("seccompProfile") or {}).get("type")
            if seccomp not in ("RuntimeDefault", "Localhost"):
                problems.append(f"{at}: seccompProfile is {seccomp or 'unset'}, not RuntimeDefault")
        for v in pod.get("volumes", []):
            if not {"configMap", "secret", "emptyDir", "projected", "downwardAPI"} & set(v):
                problems.append(f"{where}: volume {v['name']} is of a kind the standard refuses")
    return problems


def test_every_container_is_restricted_and_versioned():
    assert restriction_problems(k8s_docs()) == []


SPOILT = {
    "latest": (lambda c, pod: c.update(image="exoserve:latest"), "no version tag"),
    "no-tag": (lambda c, pod: c.update(image="exoserve"), "no version tag"),
    "old-version": (lambda c, pod: c.update(image="exoserve:0.0.1"), "not the package version"),
    "no-container-context": (lambda c, pod: c.pop("securityContext"), "readOnlyRootFilesystem is not true"),
    "no-context": (lambda c, pod: (c.pop("securityContext"), pod.pop("securityContext")), "runAsNonRoot"),
    "root": (lambda c, pod: pod["securityContext"].update(runAsUser=0), "uid 0"),
    "seccomp": (lambda c, pod: c["securityContext"].pop("seccompProfile"), None),
    "capabilities": (
        lambda c, pod: c["securityContext"]["capabilities"].update(drop=["NET_RAW"]),
        "capabilities",
    ),
    "escalation": (lambda c, pod: c["securityContext"].update(allowPrivilegeEscalation=True), "Escalation"),
    "hostPath": (lambda c, pod: pod["volumes"].append({"name": "h", "hostPath": {"path": "/"}}), "volume h"),
}


@pytest.mark.parametrize("spoilt", SPOILT)
def test_the_restriction_check_fails_on(spoilt):
    """The check above is not vacuous: it names what is wrong in each spoilt manifest."""
    spoil, problem = SPOILT[spoilt]
    dep = copy.deepcopy(deployment())
    pod = dep["spec"]["template"]["spec"]
    spoil(pod["containers"][0], pod)
    if problem is None:  # the pod's own seccomp profile still holds
        assert restriction_problems([dep]) == []
        pod["securityContext"].pop("seccompProfile")
        problem = "seccompProfile"
    found = restriction_problems([dep])
    assert any(problem in line for line in found), found


IMAGE_REF = re.compile(r"(?<![\w.-])exoserve:(latest|\d+\.\d+[\w.+-]*)")


def test_every_image_reference_is_the_package_version():
    """The compose files' images, and every exoserve:<tag> written in deploy/, the Dockerfile,
    compose.yaml and docs/deploy.md: the version, never latest."""
    composes = [ROOT / "compose.yaml", DEPLOY / "compose.yaml"]
    for f in composes:
        assert (
            yaml.safe_load(f.read_text())["services"]["exoserve"]["image"]
            == f"exoserve:{exoserve.__version__}"
        )
    texts = [*composes, ROOT / "Dockerfile", ROOT / "docs" / "deploy.md", *DEPLOY.rglob("*.yaml")]
    seen = {(f.relative_to(ROOT), tag) for f in texts for tag in IMAGE_REF.findall(f.read_text())}
    assert seen and all(tag == exoserve.__version__ for _, tag in seen), sorted(seen)


def test_the_probes_and_the_grace_period_fit_the_service():
    pod = deployment()["spec"]["template"]["spec"]
    (c,) = pod["containers"]
    ports = {p["name"] for p in c["ports"]}
    for kind in ("startupProbe", "readinessProbe", "livenessProbe"):
        probe = c[kind]
        assert probe["httpGet"]["path"] == "/v1/health" and probe["httpGet"]["port"] in ports
        assert probe.get("timeoutSeconds", 1) >= 3, f"{kind}: a busy node answers later than 1 s"
    # the liveness probe only starts once the startup probe has passed
    assert c["startupProbe"]["periodSeconds"] * c["startupProbe"]["failureThreshold"] >= 30
    pause = 0
    if "lifecycle" in c:
        command = c["lifecycle"]["preStop"]["exec"]["command"]
        assert command[0] == "sleep"
        pause = float(command[1])
    assert GRACEFUL_SHUTDOWN_S < SHUTDOWN_S
    assert pod["terminationGracePeriodSeconds"] >= 2 * (pause + SHUTDOWN_S)


def test_the_disruption_budget_and_the_autoscaler_fit_the_deployment():
    dep = deployment()
    labels = dep["spec"]["template"]["metadata"]["labels"]
    (pdb,) = k8s("PodDisruptionBudget")
    assert pdb["spec"]["selector"]["matchLabels"].items() <= labels.items()
    (hpa,) = k8s("HorizontalPodAutoscaler")
    assert hpa["spec"]["scaleTargetRef"]["name"] == dep["metadata"]["name"]
    fewest = min(dep["spec"]["replicas"], hpa["spec"]["minReplicas"])
    assert 1 <= pdb["spec"]["minAvailable"] < fewest  # a drain can always move one pod
    (svc,) = k8s("Service")
    assert svc["spec"]["selector"].items() <= labels.items()


def nginx_locations() -> dict[str, dict[str, str]]:
    """deploy/nginx/exoserve.conf's server settings ("") and each location's."""
    conf = (DEPLOY / "nginx" / "exoserve.conf").read_text()
    server = conf[conf.index("server {") :]
    out = {"": dict(re.findall(r"^    (\w+) ([^;]+);", server, re.M))}
    for path, body in re.findall(r"location (/\S*) \{(.*?)\n    \}", server, re.S):  # not @named ones
        out[path] = dict(re.findall(r"^        (\w+) ([^;]+);", body, re.M))
    return out


def test_the_ingress_has_the_timeouts_and_body_size_of_the_nginx_config():
    nginx = nginx_locations()
    (svc,) = k8s("Service")
    port_names = {p["name"] for p in svc["spec"]["ports"]}
    by_path = {}
    for ing in k8s("Ingress"):
        for rule in ing["spec"]["rules"]:
            for p in rule["http"]["paths"]:
                backend = p["backend"]["service"]
                assert backend["name"] == svc["metadata"]["name"] and backend["port"]["name"] in port_names
                by_path[p["path"]] = ing["metadata"].get("annotations", {})
    assert set(by_path) == set(nginx) - {""}, (sorted(by_path), sorted(nginx))
    prefix = "nginx.ingress.kubernetes.io/"
    for path, notes in by_path.items():
        assert notes[prefix + "proxy-read-timeout"] + "s" == nginx[path]["proxy_read_timeout"], path
        assert int(notes.get(prefix + "proxy-send-timeout", "60")) >= 60
    stream = by_path["/v1/plan/stream"]
    assert int(stream[prefix + "proxy-send-timeout"]) == int(stream[prefix + "proxy-read-timeout"])
    assert by_path["/"][prefix + "proxy-body-size"] == nginx[""]["client_max_body_size"] == "4m"
    from exoserve.api.settings import ServiceSettings

    assert ServiceSettings.model_fields["max_body_bytes"].default == 4 * 1024 * 1024


def test_the_configmap_is_the_packaged_parameter_file():
    (cm,) = k8s("ConfigMap")
    packaged = resources.files("exoserve.data").joinpath("default.toml").read_text("utf-8")
    assert cm["data"]["params.toml"] == packaged, (
        "deploy/k8s/configmap.yaml differs from exoserve/data/default.toml: copy the file into it "
        "(indented under params.toml: |)"
    )


def test_the_compose_files_use_the_image_health_check_and_pass_no_empty_key():
    image = deploy_run.dockerfile_image()
    assert image.healthcheck[0] == "bash"  # no new Python every few seconds
    for f in (
        ROOT / "compose.yaml",
        DEPLOY / "compose.yaml",
        DEPLOY / "compose.key.yaml",
        DEPLOY / "compose.lan.yaml",
        DEPLOY / "compose.tls.yaml",
    ):
        for name, svc in yaml.safe_load(f.read_text())["services"].items():
            assert "healthcheck" not in svc, f"{f.name}: {name} overrides the Dockerfile's health check"
            env = deploy_run._environment(svc.get("environment"))
            assert "EXOSERVE_API_KEY" not in env, f"{f.name}: the key goes in a secret file"


def _young_check(port: int) -> subprocess.Popen:
    """The image's health check, run as in a container that has just started: in a new PID
    namespace, where PID 1 (the check's bash itself) is seconds old."""
    image = deploy_run.dockerfile_image()
    env = {"PATH": deploy_run.BASE_PATH, "EXOSERVE_PORT": str(port)}
    return subprocess.Popen(["unshare", "--pid", "--fork", "--mount-proc", *image.healthcheck], env=env)


def test_the_health_check_waits_for_the_port_only_while_the_container_is_young():
    """Healthy as soon as the service answers, not at the next check a second later: during
    the start period a check that finds the port closed tries again (every 0.1 s, about 2 s),
    and passes once the port answers 200; after it (here: this machine's PID 1, started long
    ago) a closed port fails the check at once, as before. The port is opened by the test (a
    socket that answers the check's request with a 200 status line): what is tested is the
    check, and when the real service answers is not up to the test (the compose tests run the
    check against the real service)."""
    import os
    import socket

    if os.geteuid() != 0 or not shutil.which("unshare"):
        pytest.skip("a new PID namespace needs root and unshare")
    image = deploy_run.dockerfile_image()
    port = free_port()
    old = subprocess.run(
        image.healthcheck, env={"PATH": deploy_run.BASE_PATH, "EXOSERVE_PORT": str(port)}, timeout=60
    )
    assert old.returncode != 0
    # Young, nothing ever listening: it tries for a while, then fails.
    check = _young_check(port)
    time.sleep(0.5)
    assert check.poll() is None, "the young check gave up on the closed port at once"
    assert check.wait(timeout=60) != 0
    # Young, the port opens while it tries: it passes.
    check = _young_check(port)
    time.sleep(0.3)
    with socket.create_server(("127.0.0.1", port)) as server:
        server.settimeout(60)
        conn, _ = server.accept()
        with conn:
            conn.settimeout(60)
            assert conn.recv(1024).startswith(b"GET /v1/health HTTP/1.0")
            conn.sendall(b"HTTP/1.0 200 OK\r\ncontent-length: 0\r\n\r\n")
        assert check.wait(timeout=60) == 0


def test_the_settings_table_names_every_setting_with_its_default():
    """docs/deploy.md's table: a row per setting, and the numeric defaults are the settings'."""
    from exoserve.api.settings import ServiceSettings

    text = (ROOT / "docs" / "deploy.md").read_text()
    rows = dict(re.findall(r"^\| `EXOSERVE_(\w+)` \| ([^|]+) \|", text, re.M))
    assert set(rows) == {name.upper() for name in ServiceSettings.model_fields}
    for name, field in ServiceSettings.model_fields.items():
        cell = rows[name.upper()].strip()
        if re.fullmatch(r"[\d.]+", cell) and name != "bulk_processes":
            assert float(cell) == field.default, (name, cell, field.default)
        elif isinstance(field.default, bool):
            assert cell == str(field.default).lower(), (name, cell)


# -- the service as the containers run it -------------------------------------------------------
def _can_run():
    reason = deploy_run.cannot_run()
    if reason:
        pytest.skip(f"cannot imitate a container here: {reason}")


def _checks(run: deploy_run.Running, key: str | None) -> dict:
    """/v1/health open; the other routes need ``key`` when there is one; the stream too."""
    health = httpx.get(run.url + "/v1/health", timeout=30)
    assert health.status_code == 200 and health.json()["version"] == exoserve.__version__
    headers = {"X-API-Key": key} if key else {}
    plan = httpx.post(run.url + "/v1/plan", json=PLAN, headers=headers, timeout=60)
    assert plan.status_code == 200 and "status" in plan.json(), plan.text
    if key:
        assert httpx.post(run.url + "/v1/plan", json=PLAN, timeout=60).status_code == 401
        wrong = {"X-API-Key": key + "x"}
        assert httpx.post(run.url + "/v1/plan", json=PLAN, headers=wrong, timeout=60).status_code == 401
    with connect(
        run.url.replace("http://", "ws://") + "/v1/plan/stream", additional_headers=headers, open_timeout=60
    ) as ws:
        ws.send(json.dumps({"id": 1, **PLAN}))
        assert json.loads(ws.recv(timeout=60))["id"] == 1
    # the image's health check (Docker runs it in the container, with its environment)
    image = deploy_run.dockerfile_image()
    assert subprocess.run(image.healthcheck, env=run.env, timeout=60).returncode == 0
    # and the harness did what it says: the service's user, a read-only root
    status = Path(f"/proc/{run.proc.pid}/status").read_text()
    assert re.search(r"^Uid:\s+10001\s", status, re.M), status
    root = next(
        line
        for line in Path(f"/proc/{run.proc.pid}/mountinfo").read_text().splitlines()
        if line.split()[4] == "/"
    )
    assert "ro" in root.split()[5].split(","), root
    return health.json()


@pytest.mark.parametrize("compose", ["compose.yaml", "deploy/compose.yaml"])
def test_compose_starts_without_a_key(compose, tmp_path):
    """`docker compose up` with no key anywhere: the service is open (the file used to pass
    EXOSERVE_API_KEY="", which the service refuses: both replicas exited)."""
    _can_run()
    image = deploy_run.dockerfile_image()
    box = deploy_run.compose_container([ROOT / compose], "exoserve", {}, image)
    assert "EXOSERVE_API_KEY" not in box.env and "EXOSERVE_API_KEY_FILE" not in box.env
    assert box.read_only and "/tmp" in box.tmpfs
    run = deploy_run.start(box, tmp_path / "box")
    try:
        _checks(run, key=None)
    finally:
        deploy_run.stop(run.proc)
    # the image's check also fails when nothing answers
    closed = {**run.env, "EXOSERVE_PORT": str(free_port())}
    assert subprocess.run(image.healthcheck, env=closed, timeout=60).returncode != 0


def test_compose_starts_with_a_key_secret(tmp_path):
    """deploy/compose.yaml with deploy/compose.key.yaml: the key from a Docker secret, set up as
    the file's header says (first line of api-key beside the compose file, group 10001, 0640)."""
    _can_run()
    project = tmp_path / "deploy"
    project.mkdir()
    for name in ("compose.yaml", "compose.key.yaml"):
        shutil.copy(DEPLOY / name, project / name)
    key = secrets.token_urlsafe(24)
    (project / "api-key").write_text(key + "\n")
    shutil.chown(project / "api-key", group=10001)
    (project / "api-key").chmod(0o640)
    files = [project / "compose.yaml", project / "compose.key.yaml"]
    box = deploy_run.compose_container(files, "exoserve", {}, deploy_run.dockerfile_image())
    assert box.env["EXOSERVE_API_KEY_FILE"] == "/run/secrets/exoserve_api_key"
    assert key not in json.dumps(box.env) + " ".join(box.command)
    run = deploy_run.start(box, tmp_path / "box")
    try:
        _checks(run, key=key)
    finally:
        deploy_run.stop(run.proc)
    # The lanes' fork server built its warm service from the worker's settings: with the key
    # file in the environment it used to refuse "api_key or api_key_file, not both" at every
    # start, a traceback among the JSON log lines (the lanes then built their own, slowly)
    log = run.proc.stdout.read()
    assert "could not build the service" not in log, log
    assert all(line.startswith("{") for line in log.splitlines() if line.strip()), log


def test_settings_from_a_key_file_validate_again_and_refuse_a_second_key(tmp_path, monkeypatch):
    """EXOSERVE_API_KEY_FILE alone: ServiceSettings read from the environment validates (the
    lanes' fork server builds its settings so; its check ran twice and refused "both" at every
    start), and gives the file's key; a different api_key beside the file is still refused."""
    from pydantic import ValidationError

    from exoserve.api.settings import ServiceSettings

    key = tmp_path / "api-key"
    key.write_text("lab-key-1\n")
    monkeypatch.setenv("EXOSERVE_API_KEY_FILE", str(key))
    monkeypatch.delenv("EXOSERVE_API_KEY", raising=False)
    for settings in (ServiceSettings(), ServiceSettings.model_validate({})):
        assert settings.api_key.get_secret_value() == "lab-key-1"
    with pytest.raises(ValidationError, match="not both"):
        ServiceSettings(api_key="another-key")


def test_an_empty_key_from_compose_is_refused(tmp_path):
    """What the old deploy/compose.yaml did (EXOSERVE_API_KEY: "${EXOSERVE_API_KEY:-}"): exit 2."""
    _can_run()
    f = tmp_path / "compose.yaml"
    doc = yaml.safe_load((DEPLOY / "compose.yaml").read_text())
    doc["services"]["exoserve"]["environment"]["EXOSERVE_API_KEY"] = "${EXOSERVE_API_KEY:-}"
    f.write_text(yaml.safe_dump(doc))
    box = deploy_run.compose_container([f], "exoserve", {}, deploy_run.dockerfile_image())
    code, out = deploy_run.exits(box, tmp_path / "box")
    assert code == 2 and "the API key is empty" in out, out


def test_compose_publishes_on_loopback_and_the_lan_file_on_every_interface():
    """compose.yaml is for the lab PC itself (127.0.0.1); deploy/compose.lan.yaml publishes on
    every interface (or LAN_ADDRESS) for a headset; nginx waits for a healthy replica."""
    ports = yaml.safe_load((ROOT / "compose.yaml").read_text())["services"]["exoserve"]["ports"]
    assert ports == ["127.0.0.1:8000:8000"]
    lan = deploy_run._interpolate(yaml.safe_load((DEPLOY / "compose.lan.yaml").read_text()), {})
    assert lan["services"]["exoserve"]["ports"] == ["0.0.0.0:8000:8000"]
    one = deploy_run._interpolate(
        yaml.safe_load((DEPLOY / "compose.lan.yaml").read_text()), {"LAN_ADDRESS": "198.51.100.20"}
    )
    assert one["services"]["exoserve"]["ports"] == ["198.51.100.20:8000:8000"]
    nginx = yaml.safe_load((DEPLOY / "compose.yaml").read_text())["services"]["nginx"]
    assert nginx["depends_on"] == {"exoserve": {"condition": "service_healthy"}}


class _Lan:
    """A network namespace joined to this one by a veth pair: a 'headset' that reaches the lab
    PC at the host end's address, a non-loopback address of this machine. The pair takes a /30
    of 198.18.0.0/15 (RFC 2544's benchmarking range) that no address or route here overlaps (the
    machine's own network may be any range: this one's is TEST-NET-1), so nothing is routed
    elsewhere and the traffic never leaves the machine. Removed on exit (with the namespace)."""

    def __init__(self) -> None:
        tag = f"{os.getpid() % 100000}"
        self.ns, self.here, self.there = f"exo-lan-{tag}", f"exoh{tag}", f"exon{tag}"
        self.net = _free_subnet()
        self.HOST, self.PEER = (str(a) for a in list(self.net.hosts())[:2])

    def __enter__(self) -> _Lan:
        def ip(*args: str) -> None:
            subprocess.run(["ip", *args], check=True, capture_output=True, timeout=30)

        bits = self.net.prefixlen
        ip("netns", "add", self.ns)
        try:
            ip("link", "add", self.here, "type", "veth", "peer", "name", self.there)
            ip("link", "set", self.there, "netns", self.ns)
            ip("addr", "add", f"{self.HOST}/{bits}", "dev", self.here)
            ip("link", "set", self.here, "up")
            ip("netns", "exec", self.ns, "ip", "addr", "add", f"{self.PEER}/{bits}", "dev", self.there)
            ip("netns", "exec", self.ns, "ip", "link", "set", self.there, "up")
            ip("netns", "exec", self.ns, "ip", "link", "set", "lo", "up")
        except BaseException:
            self.__exit__()
            raise
        return self

    def run(self, code: str, *args: str) -> subprocess.CompletedProcess:
        """Python ``code`` run in the namespace (the 'headset'), with this interpreter."""
        cmd = ["ip", "netns", "exec", self.ns, sys.executable, "-c", code, *args]
        return subprocess.run(cmd, capture_output=True, text=True, timeout=120)

    def __exit__(self, *exc: object) -> None:
        subprocess.run(["ip", "netns", "delete", self.ns], capture_output=True, timeout=30)
        subprocess.run(["ip", "link", "delete", self.here], capture_output=True, timeout=30)


def _free_subnet() -> ipaddress.IPv4Network:
    """A /30 of 198.18.0.0/15 that overlaps no IPv4 address or route of this machine."""
    taken = []
    for cmd in (["ip", "-4", "-o", "addr", "show"], ["ip", "-4", "route", "show", "table", "all"]):
        text = subprocess.run(cmd, capture_output=True, text=True, timeout=30, check=True).stdout
        for word in re.findall(r"\b(\d+\.\d+\.\d+\.\d+(?:/\d+)?)\b", text):
            taken.append(ipaddress.ip_network(word, strict=False))
    for net in ipaddress.ip_network("198.18.0.0/15").subnets(new_prefix=30):
        if not any(net.overlaps(t) for t in taken):
            return net
    raise AssertionError("no free /30 in 198.18.0.0/15 for the LAN test")


_HEADSET = """
import json, sys
import httpx
from websockets.exceptions import InvalidMessage
from websockets.sync.client import connect
from websockets.exceptions import ConnectionClosed
url, key, origin = sys.argv[1:4]
plan = json.loads(sys.argv[4])
out = {"health": httpx.get(url + "/v1/health", timeout=30).status_code}
out["model_without_key"] = httpx.get(url + "/v1/model", timeout=30).status_code
out["model_with_key"] = httpx.get(url + "/v1/model", headers={"X-API-Key": key}, timeout=30).status_code
out["metrics_without_key"] = httpx.get(url + "/metrics", timeout=30).status_code
out["docs_without_key"] = httpx.get(url + "/openapi.json", timeout=30).status_code
ws_url = url.replace("http://", "ws://") + "/v1/plan/stream?api_key=" + key
with connect(ws_url, origin=origin, open_timeout=60) as ws:  # the WebGL page's origin, allowed by the profile
    ws.send(json.dumps({"id": 7, **plan}))
    out["stream"] = json.loads(ws.recv(timeout=60))["status"]
try:
    with connect(ws_url, origin="http://elsewhere.example", open_timeout=60) as ws:
        ws.recv(timeout=60)
except ConnectionClosed as exc:
    out["foreign_origin_close"] = exc.rcvd.code
print(json.dumps(out))
"""


def test_the_lan_profile_is_reached_from_another_host_with_its_key(tmp_path):
    """deploy/compose.lan.yaml run as compose runs it, published on every interface, the key a
    Docker secret and a WebGL page's origin in EXOSERVE_CORS_ORIGINS; a 'headset' in a network
    namespace of its own reaches it over the lab PC's non-loopback address: health open, the
    rest (metrics and docs too) only with the key, the stream from the allowed origin only."""
    _can_run()
    project = tmp_path / "deploy"
    project.mkdir()
    shutil.copy(DEPLOY / "compose.lan.yaml", project / "compose.lan.yaml")
    key = secrets.token_urlsafe(24)
    (project / "api-key").write_text(key + "\n")
    shutil.chown(project / "api-key", group=10001)
    (project / "api-key").chmod(0o640)
    lan = _Lan()
    origin = f"http://{lan.HOST}:8080"  # a WebGL page on the lab PC
    shell = {"EXOSERVE_CORS_ORIGINS": origin}
    box = deploy_run.compose_container(
        [project / "compose.lan.yaml"], "exoserve", shell, deploy_run.dockerfile_image()
    )
    assert box.env["EXOSERVE_OPEN_ENDPOINTS"] == "" and box.env["EXOSERVE_CORS_ORIGINS"] == origin
    with lan:
        run = deploy_run.start(box, tmp_path / "box", publish="0.0.0.0")
        try:
            done = lan.run(_HEADSET, f"http://{lan.HOST}:{run.port}", key, origin, json.dumps(PLAN))
        finally:
            deploy_run.stop(run.proc)
    assert done.returncode == 0, done.stderr
    seen = json.loads(done.stdout)
    assert seen == {
        "health": 200,
        "model_without_key": 401,
        "model_with_key": 200,
        "metrics_without_key": 401,
        "docs_without_key": 401,
        "stream": "ok",
        "foreign_origin_close": 4403,
    }, seen


def test_the_lan_profile_does_not_start_without_its_key(tmp_path):
    """No deploy/api-key beside the file: the service refuses to start (exit 2, naming the file)."""
    _can_run()
    project = tmp_path / "deploy"
    project.mkdir()
    shutil.copy(DEPLOY / "compose.lan.yaml", project / "compose.lan.yaml")
    (project / "api-key").write_text("")  # compose mounts what is there: here an empty file
    box = deploy_run.compose_container(
        [project / "compose.lan.yaml"], "exoserve", {}, deploy_run.dockerfile_image()
    )
    code, out = deploy_run.exits(box, tmp_path / "box")
    assert code == 2 and "key" in out, out


def _pod(deployment_doc: dict, key: str) -> deploy_run.Container:
    (cm,) = k8s("ConfigMap")
    return deploy_run.k8s_container(
        deployment_doc,
        {cm["metadata"]["name"]: cm},
        # as docs/deploy.md makes it: kubectl create secret generic ... --from-file=api-key=./api-key
        {"exoserve-api-key": {"api-key": key + "\n"}},
        k8s("Service"),
        deploy_run.dockerfile_image(),
    )


def test_the_kubernetes_pod_starts_with_its_configmap_and_secret(tmp_path):
    """The Deployment's container as the kubelet starts it: its command and args, its env and
    the image's, the Service's link variables unless the pod turns them off, uid/gid/fsGroup
    10001, a read-only root with the emptyDir on /tmp, the ConfigMap and the Secret mounted."""
    _can_run()
    key = secrets.token_urlsafe(24)
    box = _pod(deployment(), key)
    assert box.read_only and box.tmpfs == ("/tmp",) and box.uid == 10001 and 10001 in box.groups
    run = deploy_run.start(box, tmp_path / "box")
    try:
        health = _checks(run, key=key)
        (cm,) = k8s("ConfigMap")  # the mounted parameter file is the one the service read
        assert health["parameters_sha256"] == hashlib.sha256(cm["data"]["params.toml"].encode()).hexdigest()
    finally:
        deploy_run.stop(run.proc)


def test_without_enable_service_links_false_the_pod_would_not_start(tmp_path):
    """Kubernetes gives a pod EXOSERVE_PORT=tcp://...:8000, EXOSERVE_SERVICE_HOST, ... for the
    Service named exoserve: the service refuses them (exit 2), so the pods would crash-loop."""
    _can_run()
    dep = copy.deepcopy(deployment())
    assert dep["spec"]["template"]["spec"].pop("enableServiceLinks") is False
    code, out = deploy_run.exits(_pod(dep, "k"), tmp_path / "box")
    assert code == 2 and "EXOSERVE_SERVICE_HOST" in out, out


# -- nginx in front of two replicas -------------------------------------------------------------
TLS_INCLUDE = "include /etc/nginx/exoserve-tls/*.conf;"


def nginx_config(
    folder, upstreams: list[str], port: int, read_timeout: str | None = None, tls: str | None = None
):
    """A whole nginx.conf in ``folder`` around the committed deploy/nginx/exoserve.conf, with
    only its upstream servers (host:port) and its listening port replaced (and, given
    ``read_timeout``, the HTTP location's proxy_read_timeout); ``tls``: the file to include
    where exoserve.conf includes deploy/nginx/tls.conf (None: none, plain HTTP)."""
    conf = (DEPLOY / "nginx" / "exoserve.conf").read_text()
    assert conf.count(TLS_INCLUDE) == 1
    conf = conf.replace(TLS_INCLUDE, "" if tls is None else f"include {tls};")
    if read_timeout is not None:
        conf, n = re.subn(r"proxy_read_timeout 120s;", f"proxy_read_timeout {read_timeout};", conf)
        assert n == 1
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
        with connect(url.replace("http://", "ws://") + "/v1/plan/stream", open_timeout=60) as ws:
            for i in range(5):
                ws.send(json.dumps({"id": i, **PLAN}))
                answer = json.loads(ws.recv(timeout=60))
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


def _start_nginx(
    nginx: str, folder, main, url: str, verify: ssl.SSLContext | bool = True
) -> subprocess.Popen:
    """nginx in the foreground on ``main``; waits until it accepts connections at ``url``."""
    proc = subprocess.Popen(
        [nginx, "-p", str(folder), "-c", str(main), "-g", "daemon off;"], stderr=subprocess.PIPE
    )
    deadline = time.monotonic() + 20
    while True:
        try:
            httpx.get(url + "/v1/health", timeout=2, verify=verify)
            return proc
        except httpx.TransportError:
            pass
        assert proc.poll() is None, proc.stderr.read().decode() if proc.stderr else "nginx exited"
        assert time.monotonic() < deadline, "nginx did not answer"
        time.sleep(0.1)


def _check_json_error(r: httpx.Response, status: int) -> None:
    """nginx's own error: the API's JSON body {"detail": ...}, with Retry-After, not HTML."""
    assert r.status_code == status, (r.status_code, r.text)
    assert r.headers["content-type"].startswith("application/json"), r.headers
    body = r.json()
    assert set(body) == {"detail"} and isinstance(body["detail"], str) and "exoserve" in body["detail"], body
    assert int(r.headers["retry-after"]) >= 1, r.headers
    assert "<html" not in r.text.lower()


def test_nginx_answers_502_and_504_as_the_apis_json_error_body(tmp_path):
    """Behind the committed exoserve.conf: a replica that is gone (killed: nothing listens on
    its port) gives 502, one that accepts but never answers gives 504 (the read timeout made
    short here), both as the API's JSON error body with Retry-After, for HTTP and for the
    stream's upgrade; a replica's own answers pass through unchanged (its 422 JSON). 503 has
    the same handler (checked in the file: nginx only says 503 where it refuses)."""
    import socket

    nginx = _nginx()
    conf = (DEPLOY / "nginx" / "exoserve.conf").read_text()
    for code in (502, 503, 504):
        assert re.search(rf"^    error_page {code} @exoserve_{code};$", conf, re.M), code
        block = conf[conf.index(f"location @exoserve_{code} {{") :]
        block = block[: block.index("\n    }")]
        assert "default_type application/json;" in block and "Retry-After" in block, block
        body = re.search(rf"return {code} '(.*)\\n';", block).group(1)
        assert set(json.loads(body)) == {"detail"}, body
    # The replicas' own errors pass as they are.
    assert not re.search(r"^\s*proxy_intercept_errors\s+on", conf, re.M)

    # 502: the replica was killed (its port is free: nothing listens there).
    dead = free_port()
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    folder = tmp_path / "dead"
    folder.mkdir()
    proc = _start_nginx(nginx, folder, nginx_config(folder, [f"127.0.0.1:{dead}"], port), url)
    try:
        _check_json_error(httpx.post(url + "/v1/plan", json=PLAN, timeout=30), 502)
        _check_json_error(httpx.get(url + "/v1/model", timeout=30), 502)
        # The stream's upgrade request gets the same JSON answer (no WebSocket is opened).
        upgrade = httpx.get(
            url + "/v1/plan/stream",
            headers={
                "Upgrade": "websocket",
                "Connection": "Upgrade",
                "Sec-WebSocket-Version": "13",
                "Sec-WebSocket-Key": "dGhlIHNhbXBsZSBub25jZQ==",
            },
            timeout=30,
        )
        _check_json_error(upgrade, 502)
    finally:
        proc.terminate()
        proc.wait(timeout=10)

    # 504: the replica accepts the connection and never answers (a hung process).
    with socket.socket() as hung:
        hung.bind(("127.0.0.1", 0))
        hung.listen(16)
        port = free_port()
        url = f"http://127.0.0.1:{port}"
        folder = tmp_path / "hung"
        folder.mkdir()
        main = nginx_config(folder, [f"127.0.0.1:{hung.getsockname()[1]}"], port, read_timeout="1s")
        proc = _start_nginx(nginx, folder, main, url)
        try:
            _check_json_error(httpx.post(url + "/v1/plan", json=PLAN, timeout=60), 504)
        finally:
            proc.terminate()
            proc.wait(timeout=10)

    # A live replica's own error answers pass through nginx as the service wrote them.
    server, replica = start_server()
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    folder = tmp_path / "live"
    folder.mkdir()
    proc = _start_nginx(nginx, folder, nginx_config(folder, [replica.removeprefix("http://")], port), url)
    try:
        bad = httpx.post(url + "/v1/plan", json={**PLAN, "q": [0.3, 0.9, 0.5]}, timeout=30)
        direct = httpx.post(replica + "/v1/plan", json={**PLAN, "q": [0.3, 0.9, 0.5]}, timeout=30)
        assert bad.status_code == direct.status_code == 422 and bad.json() == direct.json()
    finally:
        proc.terminate()
        proc.wait(timeout=10)
        stop_server(server)


# -- TLS: nginx with deploy/nginx/tls.conf, the Ingress with cert-manager -----------------------
def lab_cert(folder, *names: str) -> Path:
    """scripts/lab-cert's CA and server certificate for ``names`` in ``folder``."""
    if shutil.which("openssl") is None:
        pytest.skip("openssl is missing (Debian's openssl package): scripts/lab-cert needs it")
    r = subprocess.run(
        [str(ROOT / "scripts" / "lab-cert"), "--out", str(folder), "--days", "2", *names],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    return folder


def test_nginx_serves_https_and_wss_with_a_lab_certificate_and_refuses_plain_http(tmp_path, server):
    """The committed tls.conf, included by exoserve.conf, with a certificate that scripts/lab-cert
    makes at test time: over https with its CA pinned (and nothing else trusted), /v1/health and
    a plan answer, and a stream plans over wss; a client that does not trust the lab CA is
    refused in the handshake; plain HTTP to the same server gets 426 as the API's JSON error."""
    nginx = _nginx()
    certs = lab_cert(tmp_path / "tls", "127.0.0.1", "localhost")
    tls_port, plain_port = free_port(), free_port()
    tls = (DEPLOY / "nginx" / "tls.conf").read_text()
    for old, new in (
        ("listen 8443 ssl;", f"listen 127.0.0.1:{tls_port} ssl;"),
        ("/run/secrets/exoserve_tls_crt", str(certs / "server.crt")),
        ("/run/secrets/exoserve_tls_key", str(certs / "server.key")),
    ):
        assert tls.count(old) == 1, old
        tls = tls.replace(old, new)
    (tmp_path / "tls.conf").write_text(tls)
    upstream = server  # the tests' shared service
    main = nginx_config(
        tmp_path, [upstream.removeprefix("http://")], plain_port, tls=str(tmp_path / "tls.conf")
    )
    pinned = ssl.create_default_context(cafile=str(certs / "ca.crt"))  # the lab CA only
    url = f"https://127.0.0.1:{tls_port}"
    proc = _start_nginx(nginx, tmp_path, main, url, verify=pinned)
    try:
        with httpx.Client(base_url=url, verify=pinned) as c:
            health = c.get("/v1/health")
            assert health.status_code == 200 and health.json()["status"] == "ok", health.text
            plan = c.post("/v1/plan", json=PLAN)
            assert plan.status_code == 200 and plan.json()["status"] == "ok", plan.text
        sys.path.insert(
            0, str(ROOT / "clients" / "python" / "src")
        )  # the light client, as docs/deploy.md says
        import exoserve_client

        with exoserve_client.Client(url, transport=httpx.HTTPTransport(verify=pinned)) as light:
            assert light.health().status == "ok"
        ws_url = url.replace("https://", "wss://") + "/v1/plan/stream"
        for attempt in (1, 2):
            # Once in about five CI runs (3 xdist workers) this handshake got no HTTP answer at
            # all (EOF before the status line), which did not happen in 30 runs alone. A client
            # reconnects (the Unity session with backoff): a second attempt is what a lab's
            # client does, and the first failure is reported with nginx's error log, so the
            # next one can be read. A config that breaks wss fails both.
            try:
                with connect(ws_url, ssl=pinned, origin=None, open_timeout=60) as ws:
                    ws.send(json.dumps({"id": 1, **PLAN}))
                    answer = json.loads(ws.recv(timeout=60))
                break
            except InvalidMessage as exc:
                log = (tmp_path / "logs" / "error.log").read_text(errors="replace")[-4000:]
                assert attempt == 1, f"{exc!r} twice; nginx's error log:\n{log}"
                warnings.warn(
                    f"wss handshake without an answer, reconnecting ({exc!r}); nginx's log:\n{log}",
                    stacklevel=1,
                )
        assert answer["id"] == 1 and answer["status"] == "ok", answer
        with pytest.raises(httpx.ConnectError, match="CERTIFICATE_VERIFY_FAILED"):
            httpx.get(url + "/v1/health", verify=ssl.create_default_context())  # the system's CAs
        for path in ("/v1/health", "/v1/plan"):
            r = httpx.get(f"http://127.0.0.1:{plain_port}{path}", timeout=10)
            assert r.status_code == 426 and r.headers["content-type"].startswith("application/json"), r
            assert "https://" in r.json()["detail"] and "<html" not in r.text.lower(), r.text
    finally:
        proc.terminate()
        proc.wait(timeout=10)


def test_nginx_without_tls_conf_speaks_plain_http_only(tmp_path, server):
    """exoserve.conf's include of tls.conf is a pattern: with no file there nginx starts and
    serves plain HTTP, as compose.yaml alone runs it (the image has no such folder either)."""
    nginx = _nginx()
    empty = tmp_path / "exoserve-tls"  # not made
    upstream = server  # the tests' shared service
    port = free_port()
    main = nginx_config(tmp_path, [upstream.removeprefix("http://")], port, tls=f"{empty}/*.conf")
    proc = _start_nginx(nginx, tmp_path, main, f"http://127.0.0.1:{port}")
    try:
        assert httpx.get(f"http://127.0.0.1:{port}/v1/health", timeout=10).status_code == 200
    finally:
        proc.terminate()
        proc.wait(timeout=10)


TLS_K8S = K8S / "tls"


def test_the_tls_ingresses_are_the_plain_ones_with_tls_and_the_lab_issuer():
    """deploy/k8s/tls/ingress.yaml (applied after deploy/k8s/, it replaces the Ingresses of the
    same names) is ingress.yaml plus a host, its TLS secret, cert-manager's annotation naming the
    lab's Issuer and a redirect of plain HTTP; lab-issuer.yaml holds that Issuer (a CA whose own
    certificate a self-signed Issuer makes). Every built-in kind validates strictly."""
    import kubernetes_validate

    plain = {d["metadata"]["name"]: d for d in k8s("Ingress")}
    docs = [d for f in sorted(TLS_K8S.glob("*.yaml")) for d in yaml.safe_load_all(f.read_text()) if d]
    tls = {d["metadata"]["name"]: d for d in docs if d["kind"] == "Ingress"}
    assert set(tls) == set(plain), (sorted(tls), sorted(plain))
    issuers = {d["metadata"]["name"]: d for d in docs if d["kind"] == "Issuer"}
    for name, ing in tls.items():
        kubernetes_validate.validate(ing, kubernetes_validate.latest_version(), strict=True)
        notes = dict(ing["metadata"]["annotations"])
        issuer = notes.pop("cert-manager.io/issuer")
        assert issuer in issuers and "ca" in issuers[issuer]["spec"], (issuer, sorted(issuers))
        assert notes.pop("nginx.ingress.kubernetes.io/force-ssl-redirect") == "true"
        assert notes == plain[name]["metadata"].get("annotations", {}), name
        ((entry),) = ing["spec"]["tls"]
        (rule,) = ing["spec"]["rules"]
        assert entry["hosts"] == [rule["host"]] and entry["secretName"] == "exoserve-tls", entry
        bare = copy.deepcopy(ing["spec"])
        del bare["tls"], bare["rules"][0]["host"]
        assert bare == plain[name]["spec"], name
    assert all(d["apiVersion"] == "cert-manager.io/v1" for d in docs if d["kind"] != "Ingress")
    (ca,) = [d for d in docs if d["kind"] == "Certificate"]  # the lab CA, for the Ingresses' Issuer
    assert ca["spec"]["isCA"] is True
    assert {issuers[issuer]["spec"]["ca"]["secretName"]} == {ca["spec"]["secretName"]}
    ref = ca["spec"]["issuerRef"]
    assert ref["kind"] == "Issuer" and "selfSigned" in issuers[ref["name"]]["spec"], ref


def test_compose_tls_mounts_tls_conf_where_exoserve_conf_includes_it_with_its_secrets():
    """compose.tls.yaml puts tls.conf in the folder exoserve.conf includes, gives nginx the
    certificate and key at the paths tls.conf reads, from the files scripts/lab-cert writes,
    and publishes the port tls.conf listens on."""
    overlay = yaml.safe_load((DEPLOY / "compose.tls.yaml").read_text())
    nginx = overlay["services"]["nginx"]
    ((volume),) = nginx["volumes"]
    source, target, mode = volume.split(":")
    assert (DEPLOY / source).resolve() == DEPLOY / "nginx" / "tls.conf" and mode == "ro"
    folder = re.search(r"include (\S+)/\*\.conf;", (DEPLOY / "nginx" / "exoserve.conf").read_text())
    assert folder and Path(target).parent == Path(folder.group(1)), (target, folder)
    tls = (DEPLOY / "nginx" / "tls.conf").read_text()
    read = dict(re.findall(r"^(ssl_certificate(?:_key)?) /run/secrets/(\S+);", tls, re.M))
    assert sorted(nginx["secrets"]) == sorted(read.values()), (nginx["secrets"], read)
    files = {name: overlay["secrets"][name]["file"] for name in nginx["secrets"]}
    assert files == {
        read["ssl_certificate"]: "./tls/server.crt",
        read["ssl_certificate_key"]: "./tls/server.key",
    }
    (port,) = re.findall(r"^listen (\d+) ssl;", tls, re.M)
    assert nginx["ports"] == [f"{port}:{port}"]
