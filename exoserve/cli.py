"""Command line: ``exoserve serve | pose | gymnastics | simulate | guide | view | calibrate | config |
openapi``.
It only parses arguments and prints; the work is in the library."""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import sys
import typing
from typing import Literal


def _bind_problem(host: str, port: int) -> str | None:
    """Why the service could not listen on host:port (a name that does not resolve, a port in
    use, one it may not bind), or None: tried the way uvicorn binds (SO_REUSEADDR), then let go,
    before anything starts (a busy port was JSON log lines and exit 3, after the lanes had
    started)."""
    import socket

    try:
        family, kind, proto, _, address = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)[0]
        with socket.socket(family, kind, proto) as sock:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            sock.bind(address)
    except OSError as exc:  # socket.gaierror included
        return exc.strerror or str(exc)
    return None


def _serve(args: argparse.Namespace) -> int:
    import uvicorn
    from pydantic import ValidationError

    from exoserve.api.settings import ServiceSettings

    # Settings reach every worker process through the environment: every flag is a variable.
    for name in ServiceSettings.model_fields:
        value = getattr(args, name, None)
        if value is not None:
            os.environ[f"EXOSERVE_{name.upper()}"] = (
                str(value).lower() if isinstance(value, bool) else str(value)
            )
    from exoserve.api.settings import unknown_variables

    unknown = unknown_variables(dict(os.environ))
    if unknown:
        print(f"exoserve: error: unknown setting variable {', '.join(unknown)}", file=sys.stderr)
        return 2
    try:
        settings = ServiceSettings()
    except ValidationError as exc:
        err = exc.errors(include_url=False, include_input=False)[0]
        where = ".".join(str(x) for x in err.get("loc", ())) or "settings"
        print(f"exoserve: error: {where}: {err['msg']}", file=sys.stderr)
        return 2
    if settings.viewer and _no_viewer("exoserve serve --viewer"):
        return 2
    if (problem := _bind_problem(settings.host, settings.port)) is not None:
        print(f"exoserve: error: --host {settings.host} --port {settings.port}: {problem}", file=sys.stderr)
        return 2
    from exoserve.model.config import load_config

    load_config(settings.config)  # a bad parameter file: one line, before the fork server starts
    if settings.lanes == "processes" and settings.workers == 1:  # this process is the worker:
        from exoserve.api import fork_server  # its lanes' service builds on the other core

        fork_server.start(settings)
    from exoserve.api.service import Service

    Service(settings)  # fail fast on a bad parameter file, before binding the port
    from exoserve.api.logs import log_config

    files = _raise_open_file_limit()
    needed = settings.max_connections + settings.max_streams + SPARE_FILES
    if files is not None and files < needed:
        print(
            f"exoserve: warning: the open-file limit is {files} (ulimit -n), fewer than "
            f"max_connections + max_streams + {SPARE_FILES} = {needed}: beyond it new connections, "
            "the health probe's included, are refused; raise the hard limit (ulimit -Hn, "
            "LimitNOFILE=, docker --ulimit nofile=)",
            file=sys.stderr,
        )
    if settings.workers > 1 and sys.platform == "linux":  # (macOS: fork is unsafe; Windows: none)
        _fork_workers()
    # The live viewer (one worker only, checked by the settings) is injected here, so that the
    # service never imports the viewer: this process is then the worker, built from the app.
    app: typing.Any = "exoserve.api.factory:create_app"
    if settings.viewer:
        from exoserve.api.app import create_app
        from exoserve.viewer.live import LiveViewer

        app = create_app(
            settings,
            lambda: LiveViewer(settings.config, settings.host, settings.viewer_port, settings.viewer_stale_s),
        )
    uvicorn.run(
        app,
        factory=not settings.viewer,
        host=settings.host,
        port=settings.port,
        workers=settings.workers,
        log_level=settings.log_level,
        access_log=False,  # exoserve.access writes structured lines instead
        log_config=log_config(settings.log_level),
        ws_max_size=settings.max_message_bytes,  # a larger stream message: close 1009
        # SIGTERM: open streams are closed at once (1012), requests in flight get this long
        # [s], then are cancelled; the bulk process is terminated (docs/api.md: within 2 s)
        timeout_graceful_shutdown=GRACEFUL_SHUTDOWN_S,
        # No uvicorn limit_concurrency: it counts every connection (half-open ones, idle
        # streams) and answers the health probe 503. HTTP requests and streams have limits of
        # their own, health and metrics exempt (exoserve/api/middleware.py: Limits).
        limit_concurrency=None,
        backlog=BACKLOG,
        # head and body timeouts, a head size limit, JSON errors (exoserve/api/protocol.py)
        http="exoserve.api.protocol:GuardedHttpToolsProtocol",
    )
    return 0


def _fork_workers() -> None:
    """Have uvicorn start its workers by fork from this process instead of spawning fresh
    interpreters: this process has imported the application and built the model once (the
    check above), so each worker starts with all of it imported instead of importing it again
    after this process did (two workers on the 2-core VM: the first answer after 3.3-3.8 s
    before, 1.2-1.4 s after; docs/deploy.md). Memory pages the workers do not write stay
    shared.

    Safe because nothing here has started a thread or an OpenMP team by then (the model is
    built, never planned with; OpenBLAS runs one thread: exoserve/__init__.py); each worker
    starts its lanes' threads and spawns its bulk processes after the fork, in its lifespan.
    A forked worker gets the default signal handlers back: it would inherit the supervisor's,
    which only queue a signal for the supervisor's loop, and would ignore a SIGTERM until its
    server installs its own.

    uvicorn has no setting for it: its supervisor takes the start method from
    ``uvicorn._subprocess.spawn``. tests/api/test_live_server.py checks that the workers are
    forked, so an uvicorn that moves it fails that test instead of starting slower."""
    import multiprocessing
    import signal

    from uvicorn import _subprocess

    import exoserve.api.app  # noqa: F401  (what each worker's server loads)
    import exoserve.api.protocol  # noqa: F401

    def default_signals() -> None:  # the signals uvicorn's supervisor handles
        for name in ("TERM", "HUP", "QUIT", "TTIN", "TTOU", "USR1", "USR2", "WINCH"):
            signal.signal(getattr(signal, f"SIG{name}"), signal.SIG_DFL)
        signal.signal(signal.SIGINT, signal.default_int_handler)

    os.register_at_fork(after_in_child=default_signals)
    _subprocess.spawn = multiprocessing.get_context("fork")  # type: ignore[assignment]


# Seconds SIGTERM leaves requests in flight before they are cancelled (uvicorn's graceful
# shutdown; the stop takes about 0.1 s more plus the lifespan's close).
GRACEFUL_SHUTDOWN_S = 1
# Connections the kernel may queue before the server accepts them (uvicorn's default; Linux
# caps it at net.core.somaxconn).
BACKLOG = 2048
# Open files beyond the connection and stream limits: slow connections until their head
# timeout, the model's files, pipes, the log.
SPARE_FILES = 1024


def _raise_open_file_limit() -> int | None:
    """Raise this process's soft limit of open files to its hard limit (worker processes
    inherit it): each connection is a file, and at the default soft limit of many systems
    (1024) a few hundred slow connections would make even the health probe's connection fail.
    Returns the soft limit now (None where there is no such limit)."""
    try:
        import resource
    except ImportError:  # Windows
        return None
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    if soft == resource.RLIM_INFINITY:
        return None
    wanted = hard if hard != resource.RLIM_INFINITY else 1 << 20
    for limit in (wanted, 1 << 16, 10240):  # macOS refuses more than its OPEN_MAX
        if limit <= soft:
            break
        try:
            resource.setrlimit(resource.RLIMIT_NOFILE, (limit, hard))
            return limit
        except (ValueError, OSError):
            continue
    return soft


def _pose(args: argparse.Namespace) -> int:
    import numpy as np

    from exoserve.errors import InputError
    from exoserve.model.config import load_config
    from exoserve.stiffness.exoskeleton import Exoskeleton

    cfg = load_config(args.config)
    arm = Exoskeleton(cfg).arm(args.arm)
    if args.q_deg is not None:  # in the unit given (the model's message says radians)
        for i, (value, joint) in enumerate(zip(args.q_deg, cfg.joints, strict=False)):
            lo, hi = joint.limits_deg
            if math.isfinite(value) and not lo <= value <= hi:
                raise InputError(
                    f"--q-deg: q[{i}] = {value:g} deg ({joint.name}) is outside its joint limits "
                    f"[{lo:g}, {hi:g}] deg"
                )
    q = np.radians(args.q_deg) if args.q_deg is not None else np.zeros(4)
    kin = arm.kinematics(q)
    print(
        json.dumps(
            {
                "arm": args.arm,
                "q_rad": _numbers(q),
                "hand_position_m": _numbers(kin.position.round(6)),
                "gravity_torque_Nm": _numbers(kin.gravity.round(6)),
            },
            indent=2,
        )
    )
    return 0


def _number_list(lo: float, hi: float, unit: str):
    """An argparse type: comma-separated finite numbers in [lo, hi] [unit] (a usage error
    otherwise, exit 2: an empty, a zero or a NaN speed or valve time raised a traceback, or ran
    out of memory at 1e-9 m/s)."""

    def parse(text: str) -> str:
        try:
            values = [float(v) for v in text.split(",")]
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"comma-separated numbers [{unit}] expected, got {text!r}"
            ) from None
        bad = [v for v in values if not (math.isfinite(v) and lo <= v <= hi)]
        if bad:
            raise argparse.ArgumentTypeError(f"each must lie in [{lo:g}, {hi:g}] {unit}, got {bad[0]:g}")
        return text

    return parse


def _number_in(lo: float, hi: float, unit: str):
    """An argparse type: one finite number in [lo, hi] [unit]."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"a number [{unit}] expected, got {text!r}") from None
        if not (math.isfinite(value) and lo <= value <= hi):
            raise argparse.ArgumentTypeError(f"must lie in [{lo:g}, {hi:g}] {unit}, got {value:g}")
        return value

    return parse


def _port(text: str) -> int:
    """An argparse type: a TCP port, 0-65535 (the viewer's thread failed on -1 and the command
    never exited)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"a port number 0-65535 expected, got {text!r}") from None
    if not 0 <= value <= 65535:
        raise argparse.ArgumentTypeError(f"a port number 0-65535 expected, got {value}")
    return value


def _folder(text: str) -> str:
    """An argparse type: a folder to write into (an empty one wrote into the working directory)."""
    if not text.strip():
        raise argparse.ArgumentTypeError("give a folder (an empty name writes nowhere you chose)")
    return text


def _seed(text: str) -> int:
    """An argparse type: a seed for NumPy's generator, a whole number >= 0."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"a whole number >= 0 expected, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"a whole number >= 0 expected, got {value}")
    return value


def _numbers(values) -> list[float]:
    """Floats to print: a negative zero (what rounding a tiny negative value gives) as 0.0."""
    return [float(v) + 0.0 for v in values]  # -0.0 + 0.0 is 0.0; every other value unchanged


class _Bar:
    """A progress bar (tqdm) on standard error while it is a terminal; nothing when it is
    piped or redirected, or with ``--quiet``. Called as the library's ``progress(done,
    total)``; use as a context manager (the bar is removed when the work is done)."""

    def __init__(self, args: argparse.Namespace, what: str, unit: str) -> None:
        from tqdm import tqdm

        shown = not getattr(args, "quiet", False) and sys.stderr.isatty()
        self._bar = tqdm(desc=what, unit=unit, file=sys.stderr, leave=False) if shown else None

    def __call__(self, done: int, total: int) -> None:
        if self._bar is not None:
            first = self._bar.total != total
            self._bar.total = total
            self._bar.update(done - self._bar.n)
            if first:  # draw the count at once when the total becomes known: tqdm
                self._bar.refresh()  # would skip it if the first unit took under 0.1 s

    def __enter__(self) -> _Bar:
        return self

    def __exit__(self, *exc: object) -> None:
        if self._bar is not None:
            self._bar.close()


def _gymnastics(args: argparse.Namespace) -> int:
    from exoserve.experiments.gymnastics import (
        load_scene,
        model_comparison,
        run,
        write_model_comparison,
        write_outputs,
    )
    from exoserve.model.config import load_config
    from exoserve.stiffness.exoskeleton import Exoskeleton

    cfg = load_config(args.config)
    exo = Exoskeleton.with_wearer(cfg, args.wearer or "none")
    scene = load_scene(args.scene, exo.config)
    if exo.wearer is not None:
        print(f"wearer: {args.wearer} ({exo.wearer.body_mass:g} kg, support {exo.wearer.support:g})")
    with _Bar(args, "gymnastics: plans", "point") as bar:
        report = run(
            scene,
            table2_point=args.point,
            exo=exo,
            stiffness_model=args.stiffness_model,
            preload=args.preload,
            progress=bar,
        )
    print(f"stiffness model: {args.stiffness_model}; band preload: {'on' if args.preload else 'off'}")
    print(report.format_tables())
    print("\nStiffness along the band [N/m] by model and preload (joints: the paper's; full: felt)")
    print("(push: how far the hand can be pushed along the band before the felt stiffness of plan b")
    print(" leaves +-5 % of k(b), nonlinear statics, or * its equilibrium is lost; 0 = not even 1 mm;")
    print(" lost: the push at which the equilibrium is first lost, > toward the anchor, < away;")
    print(" - none within 200 N or the joint ranges)")
    print(
        f"{'model':>6} {'preload':>7} {'pt':>3} {'k(a)':>9} {'k(b)':>9} {'k(c)':>9} {'push cm':>8} "
        f"{'lost cm':>8}  status(b)"
    )
    with _Bar(args, "gymnastics: push ranges", "row") as bar:
        rows = model_comparison(scene, exo, progress=bar)
    for row in rows:
        ks = [row[f"k_{c}_N_per_m"] for c in "abc"]
        cells = " ".join("unstable".rjust(9) if k is None else f"{k:9.2f}" for k in ks)
        push, lost = row["push_range_m"], row["equilibrium_lost_m"]
        mark = "*" if row["push_limit"] == "lost" else " "
        push_cell = "-".rjust(8) + " " if push is None else f"{100.0 * push:8.2f}{mark}"
        sense = ">" if row["equilibrium_lost_toward"] == "anchor" else "<"
        lost_cell = "-".rjust(8) if lost is None else f"{100.0 * lost:7.2f}{sense}"
        head = f"{row['model']:>6} {str(row['preload']):>7} {row['point']:>3}"
        print(f"{head} {cells} {push_cell}{lost_cell}  {row['status_b']}")
    if exo.wearer is not None:
        from exoserve.experiments.wearer_stiffness import format_table, wearer_stiffness

        print()
        print(format_table(wearer_stiffness(scene, cfg, exo.wearer, args.preload), args.wearer))
    if args.out:
        paths = write_outputs(report, args.out, figures=not args.no_figures)
        paths.append(write_model_comparison(rows, args.out))
        print("\nwrote " + ", ".join(str(p) for p in paths))
        if not args.no_figures and not any(p.suffix == ".png" for p in paths):
            print("(no figures: a case is unstable here, and an unstable case has no ellipsoid to draw)")
    return 0


def _simulate(args: argparse.Namespace) -> int:
    from exoserve.model.config import load_config, parse_config

    if args.guide:
        return _simulate_guided(args)
    if args.guide_stiffness is not None:
        print("exoserve: error: --guide-stiffness is the guidance scenes': give --guide", file=sys.stderr)
        return 2
    if args.seed is not None and args.random is None:
        print("exoserve: error: --seed is the random scenes' seed: give --random N", file=sys.stderr)
        return 2
    from exoserve.simulation.scenario import load_scene_file, with_changes
    from exoserve.simulation.study import format_table, run_table, valve_sweep

    cfg = load_config(args.config)
    if args.valve_rate is not None:
        data = cfg.model_dump()
        data["valves"]["max_rate"] = args.valve_rate
        cfg = parse_config(data, "--valve-rate")
    if args.lookahead is not None:
        data = cfg.model_dump()
        data["controller"]["predict_lookahead"] = args.lookahead
        cfg = parse_config(data, "--lookahead")
    scene = load_scene_file(args.scene)
    changes = {"stretch": args.stretch, "acceleration": args.acceleration}
    scene = with_changes(scene, **{k: v for k, v in changes.items() if v is not None})
    controllers = args.controller.split(",")
    from exoserve.simulation.controllers import CONTROLLERS

    unknown = [c for c in controllers if c not in CONTROLLERS]
    if unknown:
        print(
            f"exoserve: error: --controller: {', '.join(unknown)} unknown; "
            f"choose among {', '.join(CONTROLLERS)}",
            file=sys.stderr,
        )
        return 2
    speeds = None if args.speed is None else _numbers(args.speed.split(","))
    if args.realtime and args.service is None:
        print(
            "exoserve: error: --realtime paces the frames sent with --service: give --service",
            file=sys.stderr,
        )
        return 2
    if args.service is not None and (args.sweep or args.random is not None or args.push is not None):
        print(
            "exoserve: error: --service runs the table only (not --sweep, --random or --push)",
            file=sys.stderr,
        )
        return 2
    if args.random is not None:
        from exoserve.simulation.random_scenes import format_random, random_study

        drawn = [
            f for f, v in (("--scene", args.scene), ("--valve-ms", args.valve_ms), ("--out", args.out)) if v
        ]
        if drawn:  # (they were ignored)
            print(
                f"exoserve: error: --random draws its own scenes and valves and writes no files: drop "
                f"{', '.join(drawn)}",
                file=sys.stderr,
            )
            return 2
        if args.random < 1:
            print("exoserve: error: --random: give at least 1 scene", file=sys.stderr)
            return 2
        refused: dict[str, int] = {}
        with _Bar(args, "simulate: random scenes", "run") as bar:
            runs = random_study(
                args.random,
                0 if args.seed is None else args.seed,
                speeds or [0.3],
                controllers,
                config=cfg,
                passivity_observer=not args.no_passivity_observer,
                progress=bar,
                refused=refused,
            )
        if args.json:
            rows = [
                {"scene": r.scene, "preloaded": r.preloaded, "posture_drift_deg": r.posture_drift_deg}
                | r.summary.as_dict()
                for r in runs
            ]
            print(json.dumps(rows, indent=2))
        else:
            print(format_random(runs, args.random, 0 if args.seed is None else args.seed, refused))
        return 0
    push = None
    if args.push is not None:
        from exoserve.simulation.user import load_force_profile

        try:
            push = load_force_profile(args.push)
        except ValueError as exc:
            print(f"exoserve: error: --push: {exc}", file=sys.stderr)
            return 2
        if args.sweep:
            print("exoserve: error: --push and --sweep: choose one", file=sys.stderr)
            return 2
    remote = None
    if args.service is not None:
        if args.valve_ms is not None or args.valve_rate is not None:
            print(
                "exoserve: error: --service: the valves are the service's parameter file's", file=sys.stderr
            )
            return 2
        if args.objective != "min_pressure" or args.rate_limited or args.no_feedforward or args.no_valve_lead:
            print(
                "exoserve: error: --service: the service's session plans min_pressure with the "
                "feedforward and the lead (drop --objective, --rate-limited, --no-feedforward, "
                "--no-valve-lead)",
                file=sys.stderr,
            )
            return 2
        import httpx

        from exoserve.api.service import parameters_sha256
        from exoserve.simulation.remote import StreamSession

        key = os.environ.get("EXOSERVE_API_KEY") or None
        try:
            with httpx.Client(timeout=60.0, headers={"X-API-Key": key} if key else None) as http:
                r = http.get(args.service.rstrip("/") + "/v1/model")
            theirs = r.json()["parameters_sha256"] if r.status_code == 200 else None
        except (httpx.HTTPError, ValueError, KeyError) as exc:
            print(f"exoserve: error: --service: no answer from {args.service}: {exc}", file=sys.stderr)
            return 2
        if theirs is None:
            print(
                f"exoserve: error: --service: GET /v1/model answered {r.status_code}: {r.text[:200]}",
                file=sys.stderr,
            )
            return 2
        if theirs != parameters_sha256(args.config):
            print(
                "exoserve: error: --service: the service's parameter file is not --config's "
                f"(SHA-256 {theirs[:12]}... against {parameters_sha256(args.config)[:12]}...): "
                "simulate with the file the service loaded",
                file=sys.stderr,
            )
            return 2
        sessions: list = []

        def remote(sc):
            session = StreamSession(args.service, sc.band.target(), scene.arm, key, realtime=args.realtime)
            sessions.append(session)
            return session

    if args.sweep:
        taus = [t / 1e3 for t in _numbers(args.sweep.split(","))]
        with _Bar(args, "simulate: sweep", "run") as bar:
            summaries = valve_sweep(
                scene,
                taus,
                cfg,
                controllers,
                speeds,
                objective=args.objective,
                rate_limited=args.rate_limited,
                feedforward=not args.no_feedforward,
                valve_lead=not args.no_valve_lead,
                passivity_observer=not args.no_passivity_observer,
                progress=bar,
            )
        paths: list = []
    else:
        from exoserve.simulation.remote import SessionRefused

        try:
            with contextlib.ExitStack() as stack:
                if remote is not None:
                    stack.callback(lambda: [session.close() for session in sessions])
                summaries, paths = run_table(
                    scene,
                    cfg,
                    controllers,
                    speeds,
                    valve_time_constant=None if args.valve_ms is None else args.valve_ms / 1e3,
                    out=args.out,
                    figures=not args.no_figures,
                    objective=args.objective,
                    rate_limited=args.rate_limited,
                    push=push,
                    feedforward=not args.no_feedforward,
                    valve_lead=not args.no_valve_lead,
                    passivity_observer=not args.no_passivity_observer,
                    remote=remote,
                    progress=stack.enter_context(_Bar(args, "simulate", "run")),
                )
        except (SessionRefused, OSError, TimeoutError) as exc:
            if remote is None:
                raise
            print(f"exoserve: error: --service: {exc}", file=sys.stderr)
            return 2
    if args.json:
        print(json.dumps([s.as_dict() for s in summaries], indent=2))
    else:
        print(format_table(summaries))
        if any(s.stretch_capped for s in summaries):
            print(f"* the stretch asked for ({scene.stretch} m) is cut at the arm's reach")
        if paths:
            print("wrote " + ", ".join(str(p) for p in paths))
    return 0


def _simulate_guided(args: argparse.Namespace) -> int:
    """``simulate --guide``: the guidance scenes (exoserve.simulation.guided)."""
    stiffness = 100.0 if args.guide_stiffness is None else args.guide_stiffness  # N/m
    ignored = [f for f, v in (("--push", args.push), ("--sweep", args.sweep), ("--random", args.random)) if v]
    if ignored:  # (they were ignored)
        print(f"exoserve: error: --guide plays its own scenes: drop {', '.join(ignored)}", file=sys.stderr)
        return 2
    from exoserve.model.config import load_config
    from exoserve.simulation.guided import WEARERS, GuidedScenes, format_guided
    from exoserve.simulation.run import Simulator

    cfg = load_config(args.config)
    wearers = args.wearer.split(",")
    unknown = [w for w in wearers if w not in WEARERS]
    if unknown:
        print(
            f"exoserve: error: --wearer: {', '.join(unknown)} unknown; choose among {', '.join(WEARERS)}",
            file=sys.stderr,
        )
        return 2
    legs = [float(v) for v in args.leg.split(",")]
    if not all(0.05 <= v <= 60.0 for v in legs):
        print("exoserve: error: --leg: each leg lasts 0.05 .. 60 s", file=sys.stderr)
        return 2
    valve_ms = None if args.valve_ms is None else args.valve_ms * 1e-3
    sim = Simulator(cfg, valve_time_constant=valve_ms, wearer=args.wearer_profile)
    planned_on = None
    if args.plan_wearer is not None:
        planned_on = Simulator(cfg, valve_time_constant=valve_ms, wearer=args.plan_wearer)
    scenes = GuidedScenes(sim, planned_on)
    rows = []
    with _Bar(args, "simulate --guide", "run") as bar:
        for leg in legs:
            for w in wearers:
                rows.append(scenes.run(w, leg, stiffness, not args.no_valve_lead, not args.no_feedforward)[1])
                bar(len(rows), len(legs) * len(wearers))
    if args.json:
        print(json.dumps([r.as_dict() for r in rows], indent=2))
    else:
        print(format_guided(rows))
    return 0


def _guide(args: argparse.Namespace) -> int:
    from pathlib import Path

    from exoserve.api.guide_file import plan_guide, read_guide_request, write_guide
    from exoserve.api.service import Service
    from exoserve.api.settings import ServiceSettings
    from exoserve.errors import InputError

    direction = None
    if args.direction is not None:
        try:
            direction = [float(v) for v in args.direction.split(",")]
        except ValueError:
            raise InputError(f"--direction: three numbers x,y,z expected, got {args.direction!r}") from None
        if len(direction) != 3 or not all(map(math.isfinite, direction)) or not any(direction):
            raise InputError(
                f"--direction: three finite numbers x,y,z, not all 0, expected, got {args.direction!r}"
            )
    if args.stiffness is not None and not (math.isfinite(args.stiffness) and args.stiffness > 0.0):
        # (said once here: the service's refusal came once per point)
        raise InputError(f"--stiffness: a positive stiffness [N/m] expected, got {args.stiffness:g}")
    options: dict = {}
    if args.posture is not None:
        try:
            options["posture"] = [float(v) for v in args.posture.split(",")]
        except ValueError:
            raise InputError(
                f"--posture: four angles q1,q2,q3,q4 [rad] expected, got {args.posture!r}"
            ) from None
    for key in ("arm", "wearer"):
        if getattr(args, key) is not None:
            options[key] = getattr(args, key)
    if args.no_valve_lead:
        options["valve_lead"] = False
    req = read_guide_request(args.trajectory, args.stiffness, direction, options)
    answer = plan_guide(Service(ServiceSettings(config=args.config)), req)
    default = Path(args.trajectory).with_suffix("").name + ".guided"
    if args.out and (args.out.endswith(("/", os.sep)) or Path(args.out).is_dir()):
        prefix = str(Path(args.out) / default)  # a folder: the default names inside it
    else:
        prefix = args.out or str(Path(args.trajectory).with_suffix("")) + ".guided"
    csv_path, json_path = write_guide(answer, prefix)
    counts: dict[str, int] = {}
    for point in answer["points"]:
        counts[point["status"]] = counts.get(point["status"], 0) + 1
    print(
        f"{len(answer['points'])} points: "
        + ", ".join(f"{k} {v}" for k, v in sorted(counts.items()))
        + f"; {answer['guide']['clipped_commands']} commands clipped at the supply range; "
        f"wrote {csv_path} and {json_path}"
    )
    failing = [(i, p) for i, p in enumerate(answer["points"]) if p["status"] in _GUIDE_FAILS]
    if failing:  # written (the files say where), but not a path to drive the arm along as it is
        i, first = failing[0]
        print(
            f"exoserve guide: {len(failing)} of {len(answer['points'])} points cannot hold the path "
            f"as planned (the first: point {i}, t = {answer['guide']['t'][i]:g} s, {first['status']}: "
            f"{first['message']}); exit status 1: read the files' status column before "
            "commanding them",
            file=sys.stderr,
        )
        return 1
    return 0


# A guide's statuses that do not hold the arm on its path as planned (exit status 1): the torque
# command out of the muscles' reach, a plan that is not stable, a plan cut short
_GUIDE_FAILS = frozenset({"infeasible", "unstable", "timed_out"})


def _openapi(args: argparse.Namespace) -> int:
    from exoserve.api import create_app

    text = json.dumps(create_app().openapi(), indent=2, sort_keys=True) + "\n"
    if args.out:
        with open(args.out, "w", encoding="utf-8") as f:
            f.write(text)
    else:
        sys.stdout.write(text)
    return 0


def _calibrate(args: argparse.Namespace) -> int:
    if args.kind == "joint" and not args.joint:
        print("exoserve: error: calibrate joint needs --joint NAME", file=sys.stderr)
        return 2
    if args.kind == "wearer" and not args.profile:
        print("exoserve: error: calibrate wearer needs --profile NAME", file=sys.stderr)
        return 2
    with _Bar(args, f"calibrate {args.kind}", "step") as bar:
        text = _calibration(args, bar)
    print(text)
    return 0


def _calibration(args: argparse.Namespace, progress: _Bar) -> str:
    from exoserve.calibration import report

    loss = {"loss": args.loss, "f_scale": args.f_scale, "progress": progress}
    if args.kind == "muscle":
        text = report.muscle_command(
            args.data,
            args.out,
            args.config,
            drop_outliers=args.drop_outliers,
            units_ok=args.units_ok,
            figures=not args.no_figures,
            **loss,
        )
    elif args.kind == "wearer":
        text = report.wearer_command(
            args.data,
            args.profile,
            args.arm,
            args.out,
            config=args.config,
            drop_outliers=args.drop_outliers,
            units_ok=args.units_ok,
            **loss,
        )
    elif args.kind == "arm":
        text = report.arm_command(
            args.data,
            args.arm,
            args.out,
            config=args.config,
            drop_outliers=args.drop_outliers,
            units_ok=args.units_ok,
            **loss,
        )
    else:
        text = report.joint_command(
            args.data,
            args.joint,
            args.out,
            config=args.config,
            friction=args.friction,
            drop_outliers=args.drop_outliers,
            units_ok=args.units_ok,
            **loss,
        )
    return text


def _no_viewer(command: str) -> bool:
    """True (and a one-line error) when the viewer extra is not installed."""
    from importlib.util import find_spec

    missing = [name for name in ("viser", "yourdfpy") if find_spec(name) is None]
    if missing:
        print(
            f"exoserve: error: {command} needs the viewer ({', '.join(missing)} not installed): "
            "pip install 'exoserve[viewer]'",
            file=sys.stderr,
        )
    return bool(missing)


def _view(args: argparse.Namespace) -> int:
    if _no_viewer("exoserve view"):
        return 2
    from exoserve.model.config import load_config
    from exoserve.stiffness.exoskeleton import Exoskeleton
    from exoserve.viewer.app import (
        REPLAY_FPS,
        Viewer,
        gymnastics_points,
        load_simulation_file,
        load_trajectory_file,
    )

    exo = Exoskeleton(load_config(args.config))
    # the file read first: a bad one is one line, before the viewer's server starts
    simulation = trajectory = None
    if args.replay and args.replay.endswith(".csv"):
        simulation = load_simulation_file(args.replay, REPLAY_FPS)
    elif args.replay:
        trajectory = load_trajectory_file(args.replay)
    viewer = Viewer(exo, host=args.host, port=args.port, arm=args.arm)
    if simulation is not None:
        viewer.load_simulation(simulation, fps=REPLAY_FPS)
    elif trajectory is not None:
        arm, objective, points = trajectory
        viewer.load_replay(arm, points, objective)
    elif args.gymnastics:
        arm, points = gymnastics_points()
        viewer.load_replay(arm, points)
    print(f"exoserve view: open http://{args.host}:{args.port} (Ctrl-C stops)", flush=True)
    try:
        viewer.play()
    except KeyboardInterrupt:
        pass
    finally:
        viewer.close()
    return 0


def _config_show(args: argparse.Namespace) -> int:
    from exoserve.calibration.params_file import base_text
    from exoserve.model.config import load_config

    load_config(args.config)  # a file that does not load is an error, not a listing
    sys.stdout.write(base_text(args.config))
    return 0


def _setting_flags(parser: argparse.ArgumentParser) -> None:
    """One flag per service setting (``--max-body-bytes`` for EXOSERVE_MAX_BODY_BYTES, …),
    with the setting's own description; values are checked by the settings, in one line."""
    from exoserve.api.settings import ServiceSettings

    for name, field in ServiceSettings.model_fields.items():
        flag = "--" + name.replace("_", "-")
        help_text = f"{field.description} (EXOSERVE_{name.upper()}{_default_text(field)})"
        if field.annotation is bool:
            parser.add_argument(
                flag, dest=name, action=argparse.BooleanOptionalAction, default=None, help=help_text
            )
        else:
            choices = (
                typing.get_args(field.annotation) if typing.get_origin(field.annotation) is Literal else ()
            )
            metavar = "{" + ",".join(choices) + "}" if choices else name.upper()
            parser.add_argument(flag, dest=name, default=None, metavar=metavar, help=help_text)


def _default_text(field) -> str:
    """'; default X' for a flag's help: none where the description already says it or there is
    none (None, an empty list); booleans as on/off."""
    if "default" in (field.description or ""):
        return ""
    value = field.get_default(call_default_factory=True)
    if value is None or value in ([], ""):
        return ""
    if isinstance(value, bool):
        return "; default " + ("on" if value else "off")
    return f"; default {value}"


DESCRIPTION = (
    "exoserve: robot model and natural-stiffness planner of a pneumatic-muscle exoskeleton arm, "
    "as a service (HTTP and a WebSocket stream) and as tools. "
    "'exoserve COMMAND --help' gives a command's options."
)


def _quiet_flag(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--quiet",
        action="store_true",
        help="no progress bar (standard error shows one only while it is a terminal)",
    )


def _command(sub, name: str, summary: str, details: str = ""):
    """A sub-command: ``summary`` in the list of commands, with ``details`` in its own help."""
    return sub.add_parser(name, help=summary, description=summary + (f". {details}" if details else ""))


def build_parser() -> argparse.ArgumentParser:
    from exoserve import __version__

    parser = argparse.ArgumentParser(prog="exoserve", description=DESCRIPTION)
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    s = _command(
        sub,
        "serve",
        "run the service: /v1 over HTTP and the WebSocket stream (docs/api.md)",
        "Every flag is also an EXOSERVE_* variable (--max-body-bytes: EXOSERVE_MAX_BODY_BYTES); a "
        "flag wins over its variable. An unknown EXOSERVE_* variable or a bad value stops it with "
        "exit code 2, before the port is bound.",
    )
    _setting_flags(s)
    s.set_defaults(func=_serve)

    p = _command(
        sub,
        "pose",
        "print the hand position and the gravity torques at joint angles, as JSON",
        "Keys: arm, q_rad, hand_position_m (the base frame, to 1 µm) and gravity_torque_Nm (per "
        "joint, to 1 µN m). Angles outside a joint's limits are an error (exit code 2).",
    )
    p.add_argument("--arm", default="right", choices=["right", "left"], help="which arm (default right)")
    p.add_argument(
        "--q-deg",
        type=float,
        nargs=4,
        metavar=("Q1", "Q2", "Q3", "Q4"),
        help="joint angles in degrees (default all zero)",
    )
    p.add_argument("--config", help="model parameter TOML (default: the packaged one)")
    p.set_defaults(func=_pose)

    g = _command(
        sub,
        "gymnastics",
        "the paper's virtual-gymnastics experiment (docs/model.md §7): tables and figures",
        "Prints Table 1 (the stiffness along the band at each point: least, planned, most), "
        "Table 2 (the actuators at one point) and the stiffness by model and preload with how "
        "far the hand can be pushed; --out also writes them as CSV and JSON, with the figures.",
    )
    g.add_argument("--scene", help="scene TOML (default: the packaged scene of docs/model.md §7)")
    g.add_argument(
        "--out", help="folder for table1.csv, table2.csv, table1_models.csv, gymnastics.json, the PNGs"
    )
    g.add_argument("--config", help="model parameter TOML (default: the packaged one)")
    g.add_argument("--point", type=int, default=None, help="point of Table 2 (default: the middle one)")
    g.add_argument("--no-figures", action="store_true", help="no PNGs in --out (tables only)")
    g.add_argument(
        "--stiffness-model",
        choices=["joints", "full"],
        default="full",
        help="full: the stiffness the hand feels (default, as the service); joints: the paper's "
        "tables (Table 1 shows plan (b) in the joints model as a column either way)",
    )
    g.add_argument("--preload", action="store_true", help="the band pulls (the scene's rest_length)")
    g.add_argument(
        "--wearer",
        metavar="PROFILE",
        help="plan with this wearer profile of the parameter file in the model (support of its arm's "
        "weight) and add a table of how it changes the felt stiffness against the empty exo",
    )
    _quiet_flag(g)
    g.set_defaults(func=_gymnastics)

    sm = _command(
        sub,
        "simulate",
        "the band stretched and released in a closed-loop simulation (docs/simulation.md)",
        "Each controller (held, replan, predict, render) at each speed: the arm's dynamics, the valves, "
        "the user's hand and the service's planner at the frame rate. Prints the table (--json: the "
        "summaries); --out writes a CSV per run, a figure per speed and summary.json.",
    )
    sm.add_argument(
        "--scene",
        help="scene TOML, or a packaged scene's name: band_stretch (the default: 2 cm past the band's "
        "rest length), band_stretch_preloaded (the gymnastics scene's start, 38.8 N of preload) or "
        "band_stretch_point1 (the gymnastics scene's first point, near a singularity, 200 N/m)",
    )
    sm.add_argument("--config", help="model parameter TOML (default: the packaged one)")
    sm.add_argument("--controller", default="held,replan,predict,render", help="comma-separated controllers")
    sm.add_argument(
        "--speed",
        type=_number_list(0.01, 10.0, "m/s"),
        help="comma-separated speeds [m/s], each in [0.01, 10] (default: the scene's)",
    )
    sm.add_argument("--stretch", type=float, help="stretch [m] (default: the scene's; capped at the reach)")
    sm.add_argument(
        "--acceleration", type=float, help="the user's acceleration [m/s^2] (default: the scene's)"
    )
    sm.add_argument(
        "--objective",
        default="min_pressure",
        choices=["min_pressure", "smooth"],
        help="the plans' secondary objective (smooth: least change from the last command)",
    )
    sm.add_argument(
        "--rate-limited",
        action="store_true",
        help="cap each plan at what the valves' rate can make by the next frame (status rate_limited)",
    )
    sm.add_argument(
        "--valve-rate", type=float, help="valve rate limit [kPa/s] (default: the parameter file's)"
    )
    sm.add_argument(
        "--lookahead",
        type=float,
        help="predict's look-ahead as a fraction of (valve time constant + sensor delay + half a "
        "frame) (default: the parameter file's [controller] predict_lookahead)",
    )
    sm.add_argument(
        "--valve-ms",
        type=_number_in(0.01, 10_000.0, "ms"),
        help="valve time constant [ms], in [0.01, 10000] (default: the parameter file's)",
    )
    sm.add_argument(
        "--sweep",
        type=_number_list(0.01, 10_000.0, "ms"),
        help="comma-separated valve time constants [ms], each in [0.01, 10000]: the table at each (no files)",
    )
    sm.add_argument(
        "--push",
        help="CSV t,fx,fy,fz [s, N, robot frame]: the user pushes with this force instead of moving "
        "along the stretch (from the scene's start posture; no coupling)",
    )
    sm.add_argument(
        "--no-feedforward",
        action="store_true",
        help="render: no inverse dynamics of the intended motion in the torque command",
    )
    sm.add_argument(
        "--no-valve-lead", action="store_true", help="render: command the plan itself, not the valves' lead"
    )
    sm.add_argument(
        "--no-passivity-observer",
        action="store_true",
        help="render: keep the feedforward and the lead when the device puts energy into the user",
    )
    sm.add_argument(
        "--random",
        type=int,
        metavar="N",
        help="N random reachable scenes (postures, bands, preloads, users, valves; docs/simulation.md): "
        "each controller's median, p90 and worst, and the runs that inject energy (default speed 0.3 m/s)",
    )
    sm.add_argument(
        "--seed", type=_seed, default=None, help="--random: the scenes' seed, a whole number >= 0 (default 0)"
    )
    sm.add_argument(
        "--service",
        metavar="URL",
        help="run the render controller in a live service's stream (its rendering session, "
        "e.g. http://127.0.0.1:8000; the key from EXOSERVE_API_KEY): one message per frame, "
        "the service's parameter file's valves and frame rate; the other controllers in process",
    )
    sm.add_argument(
        "--realtime",
        action="store_true",
        help="with --service: send the frames at the frame rate of the wall clock (default: each "
        "as soon as the last is answered)",
    )
    sm.add_argument("--out", type=_folder, help="folder for the CSVs, the figures and summary.json")
    sm.add_argument("--no-figures", action="store_true", help="no PNGs in --out")
    sm.add_argument("--json", action="store_true", help="print the summaries as JSON")
    sm.add_argument(
        "--guide",
        action="store_true",
        help="robot in charge: the guidance scenes instead (the gymnastics path by minimum jerk, "
        "planned offline and played open loop; docs/simulation.md)",
    )
    sm.add_argument(
        "--wearer", default="relaxed,resisting,leading", help="--guide: comma-separated wearers' behaviour"
    )
    sm.add_argument(
        "--wearer-profile",
        default="male_75kg",
        help="--guide: the wearer's arm in the model (a [wearer] profile, or none; default male_75kg)",
    )
    sm.add_argument(
        "--plan-wearer",
        help="--guide: plan with this profile instead (none: a plan that ignores the wearer's arm)",
    )
    sm.add_argument("--leg", default="2,1", help="--guide: comma-separated seconds per leg (default 2,1)")
    sm.add_argument(
        "--guide-stiffness",
        type=_number_in(1e-3, 1e7, "N/m"),
        default=None,
        help="--guide: stiffness along the path [N/m] (default 100)",
    )
    _quiet_flag(sm)
    sm.set_defaults(func=_simulate)

    v = _command(
        sub,
        "view",
        "the browser viewer (viser, offline): the arms, the band, the stiffness ellipsoid, pressures",
        "Joint sliders and the target's settings re-plan in-process on every change; --replay or "
        "--gymnastics plays a trajectory instead (play, pause, scrub). The service's live view "
        "is 'exoserve serve --viewer'.",
    )
    v.add_argument("--host", default="127.0.0.1", help="interface to bind (default 127.0.0.1)")
    v.add_argument("--port", type=_port, default=8080, help="TCP port, 0-65535 (default 8080)")
    v.add_argument(
        "--arm",
        default="right",
        choices=["right", "left"],
        help="the arm the controls start on (default right)",
    )
    v.add_argument("--config", help="model parameter TOML (default: the packaged one)")
    v.add_argument(
        "--replay",
        help="a /v1/plan/trajectory request body (JSON) to play, or a CSV of 'exoserve simulate' "
        "(played in its own time)",
    )
    v.add_argument("--gymnastics", action="store_true", help="play the gymnastics scene's path")
    v.set_defaults(func=_view)

    c = sub.add_parser(
        "calibrate", help="fit muscle or joint parameters to measurements; write a parameter TOML"
    )
    c.add_argument(
        "kind",
        choices=["muscle", "joint", "arm", "wearer"],
        help="muscle: a test rig; joint: one joint's torques; arm: hand displacements under pushes; "
        "wearer: a profile's support from the torques holding the worn arm",
    )
    c.add_argument("data", help="the CSV (formats in docs/calibration.md)")
    c.add_argument("--joint", help="joint: which joint (its name in the parameter file)")
    c.add_argument("--profile", help="wearer: which wearer profile (its name in [wearer.profiles])")
    c.add_argument(
        "--arm", default="right", choices=["right", "left"], help="arm, wearer: which arm was measured"
    )
    c.add_argument("--config", help="base parameter TOML (default: the packaged one)")
    c.add_argument("--out", default="calibration", help="folder for calibrated.toml and the plot")
    c.add_argument("--friction", action="store_true", help="joint: fit a friction band (needs direction)")
    c.add_argument(
        "--drop-outliers", action="store_true", help="refit without rows beyond 4 robust sigmas (listed)"
    )
    c.add_argument(
        "--loss",
        default="linear",
        choices=["linear", "soft_l1", "huber", "cauchy", "arctan"],
        help="linear: least squares (default); the others weigh residuals beyond --f-scale less "
        "(a few gross errors, kept)",
    )
    c.add_argument(
        "--f-scale",
        type=float,
        metavar="F",
        help="a robust loss's margin in the data's units (muscle N, joint N m, arm m); "
        "default 1.345 robust SD of the residuals",
    )
    c.add_argument(
        "--units-ok", action="store_true", help="accept low pressures / small angle spans as given"
    )
    c.add_argument("--no-figures", action="store_true", help="no plot")
    _quiet_flag(c)
    c.set_defaults(func=_calibrate)

    cf = _command(sub, "config", "the model parameter file")
    cf_sub = cf.add_subparsers(dest="action", required=True, metavar="ACTION")
    show = _command(
        cf_sub,
        "show",
        "print the packaged parameter file (or --config FILE) once it loads",
        "A file that does not load is an error naming the field (exit code 2), not a listing.",
    )
    show.add_argument("--config", help="a parameter TOML instead of the packaged one")
    show.set_defaults(func=_config_show)

    gd = _command(
        sub,
        "guide",
        "robot in charge, planned offline: a timed path's pressures and valve commands (CSV and JSON)",
        "TRAJECTORY_FILE is a /v1/plan/trajectory body (JSON, mode guide) or a CSV t,q1,q2,q3,q4 "
        "[s, rad] or t,x,y,z [s, m: hand positions, robot frame, turned into joint angles by the "
        "inverse kinematics toward --posture] with --stiffness and --direction. Each point's "
        "pressures hold the arm there with that stiffness, the path's dynamics fed forward; the "
        "commands lead the valves' lag (docs/api.md, mode guide). Writes PREFIX.csv and PREFIX.json. "
        "Exit status 0; 1 where the files are written but some point cannot hold the path as planned "
        "(infeasible, unstable or timed_out: standard error names the first); 2 on bad input.",
    )
    gd.add_argument("trajectory", metavar="TRAJECTORY_FILE", help="the path (.json body, or .csv)")
    gd.add_argument("--stiffness", type=float, help="CSV: the guidance stiffness [N/m] along --direction")
    gd.add_argument("--direction", help="CSV: x,y,z of the stiffness's direction (robot frame)")
    gd.add_argument("--arm", choices=["right", "left"], help="the arm (default: the body's, else right)")
    gd.add_argument(
        "--wearer",
        help="a [wearer] profile of the parameter file (default: the body's, else the file's default)",
    )
    gd.add_argument(
        "--posture",
        help="CSV of hand positions: q1,q2,q3,q4 [rad], the preferred posture of the redundant joint "
        "(default: the middle of the actuation ranges)",
    )
    gd.add_argument("--no-valve-lead", action="store_true", help="command each point's plan itself")
    gd.add_argument("--config", help="model parameter TOML (default: the packaged one)")
    gd.add_argument(
        "--out",
        help="PREFIX of the outputs (default: the input's name + .guided); a folder (ending in /): "
        "the default names inside it",
    )
    gd.set_defaults(func=_guide)

    o = _command(
        sub,
        "openapi",
        "print the service's OpenAPI document (the contract, committed as clients/openapi.json)",
    )
    o.add_argument("--out", help="write to this file instead of standard output")
    o.set_defaults(func=_openapi)
    return parser


def main(argv: list[str] | None = None) -> int:
    from exoserve.errors import ConfigError, InputError

    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (ConfigError, InputError) as exc:
        print(f"exoserve: error: {exc}", file=sys.stderr)
        return 2
    except UnicodeDecodeError as exc:  # a file read as text that is not UTF-8
        print(
            f"exoserve: error: a file given is not UTF-8 text (byte {exc.start}): save it as UTF-8",
            file=sys.stderr,
        )
        return 2
    except OSError as exc:  # an --out that cannot be written, a file that cannot be read
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"exoserve: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
