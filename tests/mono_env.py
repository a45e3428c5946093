"""Where the C# tests find Mono's compiler and the assemblies they reference (Json.NET, NUnit),
the way Mono installs lay them out: Debian's packages (/usr/lib/cli, their pkg-config files),
Mono's GAC (``<prefix>/lib/mono/gac``, also Homebrew's and the macOS framework's), MONO_PATH,
pkg-config, and NuGet's caches. ``EXOSERVE_JSON_NET`` / ``EXOSERVE_NUNIT`` name a DLL outright.
"""

from __future__ import annotations

import glob
import os
import re
import shlex
import shutil
import subprocess
from collections.abc import Mapping, Sequence
from pathlib import Path

# Homebrew's prefixes (Apple silicon, Intel, Linuxbrew) and the Mono framework of mono-project's
# macOS installer: each has lib/mono/gac and lib/pkgconfig.
KNOWN_PREFIXES = (
    "/usr",
    "/usr/local",
    "/opt/homebrew",
    "/opt/homebrew/opt/mono",
    "/usr/local/opt/mono",
    "/home/linuxbrew/.linuxbrew",
    "/Library/Frameworks/Mono.framework/Versions/Current",
)

# (assembly name, pkg-config names, NuGet package id)
Assembly = tuple[str, tuple[str, ...], str]
JSON_NET: Assembly = ("Newtonsoft.Json", ("newtonsoft-json", "Newtonsoft.Json"), "Newtonsoft.Json")
NUNIT: Assembly = ("nunit.framework", ("nunit", "mono-nunit"), "NUnit")


def _prefixes(env: Mapping[str, str], known: Sequence[str] = KNOWN_PREFIXES) -> list[Path]:
    """Mono's own prefix (from where ``mono`` is) first, then the ``known`` ones."""
    out: list[Path] = []
    mono = shutil.which("mono", path=env.get("PATH"))
    if mono:
        out.append(Path(os.path.realpath(mono)).parent.parent)
    out += [Path(p) for p in known]
    seen: list[Path] = []
    for p in out:
        if p not in seen:
            seen.append(p)
    return seen


def _newest_first(paths: list[str]) -> list[Path]:
    """``paths`` that differ in a version (a NuGet cache's 9.0.1/ and 13.0.3/, a GAC's
    13.0.0.0__...), the highest version first: numbers compare as numbers, not as text."""

    def key(p: str) -> list:
        return [int(part) if i % 2 else part for i, part in enumerate(re.split(r"(\d+)", p))]

    return [Path(p) for p in sorted(paths, key=key, reverse=True)]


def _pkg_config(
    names: tuple[str, ...], dll: str, env: Mapping[str, str], known: Sequence[str] = KNOWN_PREFIXES
) -> list[Path]:
    """The ``-r:`` paths pkg-config gives for any of ``names`` (PKG_CONFIG_PATH, plus each
    prefix's lib/pkgconfig)."""
    exe = shutil.which("pkg-config", path=env.get("PATH"))
    if not exe:
        return []
    dirs = [d for d in env.get("PKG_CONFIG_PATH", "").split(os.pathsep) if d]
    for prefix in _prefixes(env, known):
        dirs += [str(prefix / "lib" / "pkgconfig"), str(prefix / "share" / "pkgconfig")]
    run_env = {**env, "PKG_CONFIG_PATH": os.pathsep.join(dirs)}
    out: list[Path] = []
    for name in names:
        try:
            r = subprocess.run([exe, "--libs", name], capture_output=True, text=True, env=run_env, timeout=30)
        except (OSError, subprocess.SubprocessError):
            continue
        if r.returncode != 0:
            continue
        for word in shlex.split(r.stdout):
            for flag in ("-r:", "/r:", "-reference:", "/reference:"):
                if word.startswith(flag) and Path(word[len(flag) :]).name.lower() == f"{dll}.dll".lower():
                    out.append(Path(word[len(flag) :]))
    return out


def find_assembly(
    kind: Assembly, env: Mapping[str, str] | None = None, prefixes: Sequence[str] = KNOWN_PREFIXES
) -> Path | None:
    """The path of the assembly ``kind`` (``JSON_NET`` or ``NUNIT``), or None: looked for in
    the order an explicit variable, MONO_PATH, pkg-config, the GAC of each prefix (the one of
    the ``mono`` on ``env``'s PATH, then ``prefixes``), ``<prefix>/lib/cli``, NuGet's caches
    (NUGET_PACKAGES, ~/.nuget/packages); the highest version where several are installed."""
    env = os.environ if env is None else env
    dll, pc_names, package = kind
    explicit = env.get("EXOSERVE_JSON_NET" if dll == "Newtonsoft.Json" else "EXOSERVE_NUNIT")
    candidates: list[Path] = []
    if explicit:
        candidates.append(Path(explicit))
    for d in env.get("MONO_PATH", "").split(os.pathsep):
        if d:
            candidates.append(Path(d) / f"{dll}.dll")
    candidates += _pkg_config(pc_names, dll, env, prefixes)
    for prefix in _prefixes(env, prefixes):
        for pattern in (
            f"lib/mono/gac/{dll}/*/{dll}.dll",
            f"lib/cli/{dll}-*/{dll}.dll",
            f"lib/mono/4.5/{dll}.dll",
        ):
            candidates += _newest_first(glob.glob(str(prefix / pattern)))
    home = env.get("HOME")
    nuget = [env.get("NUGET_PACKAGES", ""), str(Path(home) / ".nuget" / "packages") if home else ""]
    for root in filter(None, nuget):
        # the global cache (<id lowercased>/<version>/) and `nuget install`'s layout (<id>.<version>/)
        for pattern in (f"{package.lower()}/*/lib/net45/{dll}.dll", f"{package}.*/lib/net45/{dll}.dll"):
            candidates += _newest_first(glob.glob(str(Path(root) / pattern)))
    for c in candidates:
        if c.is_file():
            return c
    return None


def missing_message(what: str) -> str:
    """What to install, said where the C# tests are skipped."""
    return (
        f"the C# tests need {what}: scripts/ensure-mono installs Debian's packages (mono-mcs, "
        "mono-runtime, libnewtonsoft-json-cil-dev, libnunit-framework2.6.3-cil); on macOS "
        "`brew install mono` brings mcs and mono but neither Json.NET nor NUnit: get "
        "Newtonsoft.Json and NUnit from NuGet (`nuget install Newtonsoft.Json -OutputDirectory "
        "~/.nuget/packages`, likewise `NUnit -Version 3.5.0`), or set EXOSERVE_JSON_NET / "
        "EXOSERVE_NUNIT to the DLL, or put its folder on MONO_PATH"
    )


def nunit_dll(env: Mapping[str, str] | None = None) -> Path | None:
    """NUnit's framework assembly (Debian: libnunit-framework2.6.3-cil), or None."""
    return find_assembly(NUNIT, env)
