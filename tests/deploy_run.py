"""Run the service as its container would, where no container engine runs: with the command and
the environment that the Dockerfile and a compose file or the Kubernetes manifests give it, as
the user they name, on the read-only root filesystem they ask for, with their tmpfs and their
mounted files (Docker secrets; a ConfigMap and a Secret).

How: a private mount namespace (``unshare -m``, root only) in which every mount is read-only,
the mounted files are laid over the directories they go in (overlayfs, so /etc and /run keep
their contents), and a tmpfs is mounted where one is asked for; then ``setpriv`` takes the
user and group, drops every capability and sets no-new-privileges. Not reproduced: seccomp,
and the image's own filesystem.

What differs from the container, and why: the image's venv (/opt/exoserve) is this checkout's
venv, which holds the same package; the service listens on 127.0.0.1 and a free port where the
container listens on 0.0.0.0:8000, as the tests share this machine's network. Any other host
or port (a wrong value from the environment, say) is left as it is."""

from __future__ import annotations

import json
import os
import re
import shlex
import shutil
import stat
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath

import httpx
import yaml

from tests.conftest import ROOT, free_port

IMAGE_VENV = "/opt/exoserve"  # where the Dockerfile installs the project
BASE_PATH = "/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin"  # Debian images' PATH
CONTAINER_HOST, CONTAINER_PORT = "0.0.0.0", "8000"


@dataclass
class Image:
    """The final stage of the Dockerfile: what a container of it starts with."""

    env: dict[str, str]
    cmd: list[str]
    user: str
    workdir: str
    healthcheck: list[str]  # HEALTHCHECK's CMD, exec form


@dataclass
class File:
    content: bytes
    mode: int
    uid: int = 0
    gid: int = 0


@dataclass
class Container:
    """One container as it runs: command, environment, user, filesystem."""

    command: list[str]
    env: dict[str, str]
    uid: int
    gid: int
    groups: tuple[int, ...] = ()
    workdir: str = "/"
    read_only: bool = False
    tmpfs: tuple[str, ...] = ()
    files: dict[str, File] = field(default_factory=dict)  # path in the container -> file
    drop_capabilities: bool = False
    no_new_privileges: bool = False


# -- the image ----------------------------------------------------------------------------------
def _instructions(text: str) -> list[tuple[str, str]]:
    """The Dockerfile's instructions (continuation lines joined, comments dropped)."""
    out, buf = [], ""
    for raw in text.splitlines():
        line = raw.strip()
        if line.startswith("#") or (not line and not buf):
            continue
        if line.endswith("\\"):
            buf += line[:-1] + " "
            continue
        word, _, rest = (buf + line).strip().partition(" ")
        out.append((word.upper(), rest.strip()))
        buf = ""
    return out


def _expand(value: str, env: dict[str, str]) -> str:
    return re.sub(r"\$\{?([A-Za-z_][A-Za-z0-9_]*)\}?", lambda m: env.get(m.group(1), ""), value)


def dockerfile_image(path: Path = ROOT / "Dockerfile") -> Image:
    instructions = _instructions(path.read_text())
    last_from = max(i for i, (word, _) in enumerate(instructions) if word == "FROM")
    env, cmd, user, workdir, check = {"PATH": BASE_PATH}, [], "0", "/", []
    for word, rest in instructions[last_from + 1 :]:
        if word == "ENV":
            for item in shlex.split(rest):
                name, eq, value = item.partition("=")
                assert eq, f"ENV {item}: only the NAME=value form is read here"
                env[name] = _expand(value, env)
        elif word == "ENTRYPOINT":
            raise NotImplementedError("an ENTRYPOINT: compose and Kubernetes rules not written here")
        elif word == "USER":
            user = rest
        elif word == "WORKDIR":
            workdir = rest
        elif word == "CMD":
            cmd = json.loads(rest)
        elif word == "HEALTHCHECK":
            m = re.search(r"\bCMD\s+(\[.*\])\s*$", rest)
            assert m, "HEALTHCHECK without an exec-form CMD"
            check = json.loads(m.group(1))
    return Image(env, cmd, user, workdir, check)


def _user(spec: str) -> tuple[int, int]:
    uid, _, gid = str(spec).partition(":")
    return int(uid), int(gid or 0)


def _venv_here(env: dict[str, str]) -> dict[str, str]:
    """The image's venv is this checkout's venv."""
    return {k: v.replace(IMAGE_VENV, sys.prefix) for k, v in env.items()}


# -- compose ------------------------------------------------------------------------------------
_VAR = re.compile(r"\$(?:(\$)|\{([A-Za-z_][A-Za-z0-9_]*)(?:(:?[-?+])([^}]*))?\}|([A-Za-z_][A-Za-z0-9_]*))")


def _interpolate(obj, shell: dict[str, str]):
    """Compose's ${VAR}, ${VAR:-default}, ${VAR-default}, ${VAR:?error}, ${VAR:+other}, $$."""
    if isinstance(obj, dict):
        return {k: _interpolate(v, shell) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_interpolate(v, shell) for v in obj]
    if not isinstance(obj, str):
        return obj

    def one(m: re.Match) -> str:
        if m.group(1):
            return "$"
        name, op, arg = m.group(2) or m.group(5), m.group(3), m.group(4) or ""
        value = shell.get(name)
        if op is None:
            return value or ""
        missing = value is None or (op.startswith(":") and value == "")
        if op[-1] == "-":
            return arg if missing else value
        if op[-1] == "?":
            if missing:
                raise ValueError(f"compose: {name}: {arg}")
            return value
        return "" if missing else arg

    return _VAR.sub(one, obj)


def _environment(value) -> dict[str, str | None]:
    if value is None:
        return {}
    if isinstance(value, list):
        return dict((item.split("=", 1) + [None])[:2] if "=" in item else (item, None) for item in value)
    return dict(value)


_MERGED_LISTS = {"secrets", "tmpfs", "cap_drop", "cap_add", "security_opt", "expose", "ports"}


def _merge(base: dict, over: dict) -> dict:
    """Compose's merge of a later file into an earlier one, for the keys the files here use:
    mappings merge, environment merges by name, the lists above are joined, the rest replaced."""
    out = dict(base)
    for key, value in over.items():
        if key == "environment":
            out[key] = {**_environment(base.get(key)), **_environment(value)}
        elif isinstance(value, dict) and isinstance(base.get(key), dict):
            out[key] = _merge(base[key], value)
        elif key in _MERGED_LISTS and isinstance(base.get(key), list):
            out[key] = base[key] + [v for v in value if v not in base[key]]
        else:
            out[key] = value
    return out


def compose_container(files: list[Path], service: str, shell: dict[str, str], image: Image) -> Container:
    """The container compose starts for ``service`` from ``files`` (as ``-f a -f b``), with the
    shell environment ``shell``. Relative paths are the first file's folder's, as compose's."""
    merged: dict = {}
    for f in files:
        merged = _merge(merged, _interpolate(yaml.safe_load(f.read_text()), shell))
    svc = merged["services"][service]
    for key in ("entrypoint", "volumes", "env_file", "user", "working_dir"):
        if key in svc:
            raise NotImplementedError(f"compose {key}: not read here")
    env = {}
    for name, value in _environment(svc.get("environment")).items():
        if value is None:  # "NAME:" takes the shell's value, and is unset when the shell has none
            if name in shell:
                env[name] = shell[name]
        else:
            env[name] = str(value).lower() if isinstance(value, bool) else str(value)
    command = svc.get("command", image.cmd)
    if isinstance(command, str):
        command = shlex.split(command)
    files_in = {}
    project = files[0].parent
    for ref in svc.get("secrets", []):
        source = ref if isinstance(ref, str) else ref["source"]
        target = source if isinstance(ref, str) else ref.get("target", source)
        host = (project / merged["secrets"][source]["file"]).resolve()
        st = host.stat()  # a bind mount: the host file's owner and mode
        path = target if target.startswith("/") else f"/run/secrets/{target}"
        files_in[path] = File(host.read_bytes(), stat.S_IMODE(st.st_mode), st.st_uid, st.st_gid)
    tmpfs = svc.get("tmpfs", [])
    uid, gid = _user(image.user)
    return Container(
        command=list(command),
        env=_venv_here({**image.env, **env}),
        uid=uid,
        gid=gid,
        workdir=image.workdir,
        read_only=bool(svc.get("read_only")),
        tmpfs=tuple([tmpfs] if isinstance(tmpfs, str) else tmpfs),
        files=files_in,
        drop_capabilities="ALL" in svc.get("cap_drop", []),
        no_new_privileges="no-new-privileges:true" in svc.get("security_opt", []),
    )


# -- Kubernetes ---------------------------------------------------------------------------------
CLUSTER_IP = "10.96.0.10"


def service_links(services: list[dict]) -> dict[str, str]:
    """The variables the kubelet gives every pod for each Service of its namespace (unless the
    pod says enableServiceLinks: false), as Docker links name them."""
    env = {}
    for svc in services:
        name = svc["metadata"]["name"].upper().replace("-", "_")
        ports = svc["spec"]["ports"]
        for i, p in enumerate(ports):
            proto = p.get("protocol", "TCP")
            url = f"{proto.lower()}://{CLUSTER_IP}:{p['port']}"
            if i == 0:
                env[f"{name}_SERVICE_HOST"] = CLUSTER_IP
                env[f"{name}_SERVICE_PORT"] = str(p["port"])
                env[f"{name}_PORT"] = url
            if "name" in p:
                env[f"{name}_SERVICE_PORT_{p['name'].upper().replace('-', '_')}"] = str(p["port"])
            base = f"{name}_PORT_{p['port']}_{proto}"
            env.update({base: url, base + "_PROTO": proto.lower(), base + "_PORT": str(p["port"])})
            env[base + "_ADDR"] = CLUSTER_IP
    return env


def k8s_container(
    deployment: dict,
    configmaps: dict[str, dict],
    secrets: dict[str, dict[str, str]],
    services: list[dict],
    image: Image,
) -> Container:
    """The container the kubelet starts for ``deployment``'s pod: ``configmaps`` by name (the
    manifests), ``secrets`` by name ({key: value}, as ``kubectl create secret`` makes them),
    ``services`` the namespace's Services."""
    pod = deployment["spec"]["template"]["spec"]
    (c,) = pod["containers"]
    if "command" in c:
        command = c["command"] + c.get("args", [])
    else:
        command = c.get("args", image.cmd)  # the image has no ENTRYPOINT
    env = {
        "KUBERNETES_SERVICE_HOST": "10.96.0.1",
        "KUBERNETES_SERVICE_PORT": "443",
        **(service_links(services) if pod.get("enableServiceLinks", True) else {}),
    }
    for var in c.get("env", []):
        if "value" not in var:
            raise NotImplementedError(f"env {var['name']}: only value is read here")
        env[var["name"]] = var["value"]
    psc, csc = pod.get("securityContext", {}), c.get("securityContext", {})
    image_uid, image_gid = _user(image.user)
    uid = csc.get("runAsUser", psc.get("runAsUser", image_uid))
    gid = csc.get("runAsGroup", psc.get("runAsGroup", image_gid))
    if csc.get("runAsNonRoot", psc.get("runAsNonRoot")) and uid == 0:
        raise AssertionError("runAsNonRoot with uid 0: the kubelet would not start the container")
    fs_group = psc.get("fsGroup")
    groups = tuple(psc.get("supplementalGroups", [])) + ((fs_group,) if fs_group is not None else ())
    volumes = {v["name"]: v for v in pod.get("volumes", [])}
    tmpfs, files = [], {}
    for mount in c.get("volumeMounts", []):
        vol, where = volumes[mount["name"]], PurePosixPath(mount["mountPath"])
        if "emptyDir" in vol:
            tmpfs.append(str(where))
            continue
        if "configMap" in vol:
            src, data = vol["configMap"], configmaps[vol["configMap"]["name"]]["data"]
        elif "secret" in vol:
            src, data = vol["secret"], secrets[vol["secret"]["secretName"]]
        else:
            raise NotImplementedError(f"volume {mount['name']}: only emptyDir, configMap, secret")
        items = src.get("items") or [{"key": k, "path": k} for k in data]
        for item in items:
            mode = item.get("mode", src.get("defaultMode", 0o644))
            # the kubelet gives the files of a pod with an fsGroup to that group
            files[str(where / item["path"])] = File(data[item["key"]].encode(), mode, 0, fs_group or 0)
    return Container(
        command=list(command),
        env=_venv_here({**image.env, **env}),
        uid=uid,
        gid=gid,
        groups=groups,
        workdir=c.get("workingDir", image.workdir),
        read_only=bool(csc.get("readOnlyRootFilesystem")),
        tmpfs=tuple(tmpfs),
        files=files,
        drop_capabilities="ALL" in csc.get("capabilities", {}).get("drop", []),
        no_new_privileges=csc.get("allowPrivilegeEscalation") is False,
    )


# -- running it ---------------------------------------------------------------------------------
def cannot_run() -> str | None:
    """Why containers cannot be imitated on this machine (None: they can)."""
    if os.geteuid() != 0:
        return "needs root (a mount namespace, setpriv)"
    for tool in ("unshare", "setpriv", "mount"):
        if not shutil.which(tool):
            return f"{tool} is missing"
    if subprocess.run(["unshare", "-m", "true"], capture_output=True).returncode != 0:
        return "unshare -m is refused here"
    return None


def on_loopback(
    command: list[str], env: dict[str, str], port: int, host: str = "127.0.0.1"
) -> tuple[list[str], dict[str, str]]:
    """The container's 0.0.0.0:8000 as ``host``:``port`` (the address compose publishes it on:
    loopback unless a test publishes it as a LAN file does); any other host or port kept."""
    cmd, env = list(command), dict(env)
    for i, arg in enumerate(cmd):
        for flag, was, now in (
            ("--host", CONTAINER_HOST, host),
            ("--port", CONTAINER_PORT, str(port)),
        ):
            if arg == flag and i + 1 < len(cmd) and cmd[i + 1] == was:
                cmd[i + 1] = now
            elif arg == f"{flag}={was}":
                cmd[i] = f"{flag}={now}"
    for var, was, now in (
        ("EXOSERVE_HOST", CONTAINER_HOST, host),
        ("EXOSERVE_PORT", CONTAINER_PORT, str(port)),
    ):
        if env.get(var, was) == was:
            env[var] = now
    return cmd, env


def _existing_ancestor(path: PurePosixPath) -> PurePosixPath:
    while not os.path.isdir(path):
        path = path.parent
    return path


def _layers(box: Container, work: Path) -> list[tuple[str, Path]]:
    """Overlay mounts (directory, upper folder): the mounted files over the nearest existing
    directory above them, and the directories of this interpreter and checkout that the
    container's user could not enter (a Python under /root)."""
    uppers: dict[str, Path] = {}

    def upper(directory: str, extra_mode: int = 0) -> Path:
        if directory not in uppers:
            up = work / f"layer{len(uppers)}"
            up.mkdir()
            os.chmod(up, stat.S_IMODE(os.stat(directory).st_mode) | extra_mode)
            uppers[directory] = up
        return uppers[directory]

    needed = {sys.prefix, sys.base_prefix, os.path.dirname(os.path.realpath(sys.executable)), str(ROOT)}
    for path in sorted(needed | {os.path.realpath(p) for p in needed}):
        for d in reversed(PurePosixPath(path).parents):
            if str(d) != "/" and not os.stat(d).st_mode & stat.S_IXOTH:
                os.chmod(upper(str(d)), stat.S_IMODE(os.stat(d).st_mode) | 0o005)
    for target, f in box.files.items():
        t = PurePosixPath(target)
        base = _existing_ancestor(t.parent)
        assert str(base) != "/", f"{target}: a file under a new top-level folder is not imitated"
        dest = upper(str(base)) / t.relative_to(base)
        dest.parent.mkdir(parents=True, exist_ok=True, mode=0o755)
        dest.write_bytes(f.content)
        os.chown(dest, f.uid, f.gid)
        os.chmod(dest, f.mode)
    return sorted(uppers.items(), key=lambda kv: len(kv[0]))


def _script(box: Container, work: Path) -> str:
    q = shlex.quote
    lines = ["set -eu"]
    for i, (directory, up) in enumerate(_layers(box, work)):
        (work / f"work{i}").mkdir()
        opts = f"lowerdir={directory},upperdir={up},workdir={work / f'work{i}'}"
        lines.append(f"mount -t overlay overlay -o {q(opts)} {q(directory)}")
    if box.read_only:
        # Every mount read-only but the kernel's own and the network namespaces' handles (nsfs
        # mounts under /run/netns or /run/docker/netns, which `ip netns` or Docker leave on the
        # host — scripts/docker-smoke's /run/docker/netns/default — and which cannot be remounted).
        lines.append(
            "awk '{for (i = 7; i <= NF; i++) if ($i == \"-\") {print $5, $(i + 1); break}}' "
            "/proc/self/mountinfo | while read -r m fs; do "
            "case $m in /proc*|/sys*|/dev*|/run/netns*|/run/docker/netns*) continue;; esac; "
            '[ "$fs" = nsfs ] && continue; mount -o remount,bind,ro "$m"; done'
        )
    # The checkout (and its venv, the image's) stays visible where a tmpfs covers it (a clone
    # under /tmp): held on /mnt while the tmpfs is mounted, then moved back, read-only.
    keep = str(Path(sys.prefix).resolve().parent)
    for target in box.tmpfs:
        assert os.path.isdir(target), f"tmpfs {target}: the folder must exist here"
        covered = keep == target or keep.startswith(target.rstrip("/") + "/")
        if covered:
            lines.append(f"mount -n --bind {q(keep)} /mnt")
        lines.append(f"mount -t tmpfs -o mode=1777,nosuid,nodev tmpfs {q(target)}")
        if covered:
            lines.append(f"mkdir -p {q(keep)} && mount -n --move /mnt {q(keep)}")
            if box.read_only:
                lines.append(f"mount -n -o remount,bind,ro {q(keep)}")
    lines.append(f"cd {q(box.workdir)}")
    priv = [f"--reuid={box.uid}", f"--regid={box.gid}"]
    priv.append("--groups=" + ",".join(map(str, box.groups)) if box.groups else "--clear-groups")
    if box.drop_capabilities:
        priv += ["--inh-caps=-all", "--bounding-set=-all"]
    if box.no_new_privileges:
        priv.append("--no-new-privs")
    lines.append(f'exec setpriv {" ".join(priv)} -- "$@"')
    return "\n".join(lines)


@dataclass
class Running:
    proc: subprocess.Popen
    url: str
    env: dict[str, str]  # the environment the service was given (port and host substituted)
    port: int


def start(box: Container, work: Path, timeout: float = 120.0, publish: str = "127.0.0.1") -> Running:
    """Start ``box`` and wait until /v1/health answers 200 (AssertionError with the service's
    output if it exits first). ``publish``: the host address its port is published on
    (``0.0.0.0``: every interface, as compose's ``"0.0.0.0:8000:8000"``)."""
    port = free_port()
    command, env = on_loopback(box.command, box.env, port, publish)
    work.mkdir(parents=True, exist_ok=True)
    proc = subprocess.Popen(
        ["unshare", "-m", "--propagation", "private", "sh", "-c", _script(box, work), "sh", *command],
        env=env,  # exactly the container's: unshare, sh and setpriv pass it on
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    url = f"http://{'127.0.0.1' if publish in ('0.0.0.0', '127.0.0.1') else publish}:{port}"
    deadline = time.monotonic() + timeout
    while True:
        if proc.poll() is not None:
            raise AssertionError(f"the service exited with {proc.returncode}:\n{proc.stdout.read()}")
        try:
            if httpx.get(url + "/v1/health", timeout=5).status_code == 200:
                return Running(proc, url, env, port)
        except httpx.TransportError:
            pass
        if time.monotonic() > deadline:
            stop(proc)
            raise AssertionError(f"no answer from /v1/health in {timeout} s:\n{proc.stdout.read()}")
        time.sleep(0.2)


def exits(box: Container, work: Path, timeout: float = 120.0) -> tuple[int, str]:
    """Run ``box`` expecting it to exit by itself: (exit code, output)."""
    command, env = on_loopback(box.command, box.env, free_port())
    work.mkdir(parents=True, exist_ok=True)
    done = subprocess.run(
        ["unshare", "-m", "--propagation", "private", "sh", "-c", _script(box, work), "sh", *command],
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    return done.returncode, done.stdout + done.stderr


def stop(proc: subprocess.Popen) -> None:
    proc.terminate()
    try:
        proc.wait(timeout=30)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
