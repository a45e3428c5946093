"""What ``exoserve calibrate`` does: fit, write the marked parameter file, compare Table 1.

The command-line layer only parses arguments and calls :func:`muscle_command` or
:func:`joint_command`; both return the report text and write their files to ``out``.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable
from pathlib import Path

from exoserve.calibration import joint as cal_joint
from exoserve.calibration import muscle as cal_muscle
from exoserve.calibration import params_file
from exoserve.calibration.fit import check_loss
from exoserve.errors import ConfigError, InputError
from exoserve.model.config import load_config


def _header(kind: str, source: str, sha256: str, base: str | Path | None, fitted: list[str]) -> str:
    return (
        f"exoserve parameter file, {kind} calibration (exoserve calibrate {kind}).\n"
        f"Fitted from {source} (sha256 {sha256}): {', '.join(fitted)} (marked CALIBRATED below).\n"
        f"Every other value is that of {base or 'the packaged default'} (marked ASSUMED where assumed)."
    )


def _write(out: str | Path, text: str) -> Path:
    """``out``/calibrated.toml (the folder made if needed), parsed back."""
    folder = Path(out)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "calibrated.toml"
    params_file.write(path, text)
    return path


Progress = Callable[[int, int], None]


class _Steps:
    """Counts a command's steps (the fit, the figure, Table 1 under each file) for a
    ``progress(done, total)`` callback (None: no calls)."""

    def __init__(self, progress: Progress | None, total: int) -> None:
        self.progress, self.total, self.count = progress, total, 0

    def done(self) -> None:
        self.count += 1
        if self.progress is not None:
            self.progress(self.count, self.total)


def table1_comparison(old: str | Path | None, new: str | Path, steps: _Steps | None = None) -> str:
    """Gymnastics Table 1 (full model, stiffness along the band [N/m]) under both files
    (``steps``: one step done after each file's table)."""
    from exoserve.experiments.gymnastics import load_scene, run

    lines = ["gymnastics Table 1, full model, stiffness along the band [N/m] (before -> after):"]
    reports: list = []
    for path in (old, new):
        try:
            cfg = load_config(path)
            reports.append(run(load_scene(config=cfg), config_path=path, stiffness_model="full"))
        except (ConfigError, InputError) as exc:
            reports.append(None)
            lines.append(f"  {'before' if path is old else 'after'}: not comparable ({exc})")
        if steps is not None:
            steps.done()
    if None in reports:
        return "\n".join(lines)
    before, after = (r.table1() for r in reports)  # type: ignore[union-attr]
    for a, b in zip(before, after, strict=True):
        cells = []
        for case in ("a", "b", "c"):
            x, y = a[f"k_{case}_N_per_m"], b[f"k_{case}_N_per_m"]
            change = f"{100 * (y - x) / x:+.1f} %" if x and math.isfinite(x) and math.isfinite(y) else ""
            cells.append(f"k_{case} {x:8.2f} -> {y:8.2f} ({change})")
        lines.append(f"  point {a['point']}: " + "; ".join(cells))
    return "\n".join(lines)


def muscle_command(
    csv: str | Path,
    out: str | Path,
    config: str | Path | None = None,
    drop_outliers: bool = False,
    units_ok: bool = False,
    figures: bool = True,
    loss: str = "linear",
    f_scale: float | None = None,
    progress: Progress | None = None,
) -> str:
    """Fit the muscle law to ``csv``; write ``out``/calibrated.toml (and muscle_fit.png).

    ``loss``/``f_scale``: least squares, or a robust loss with its margin [N] (fit.LOSSES);
    ``progress(done, total)``: called after each step (the fit, the figure, Table 1 before
    and after).
    """
    check_loss(loss, f_scale)
    steps = _Steps(progress, 4 if figures else 3)
    cfg = load_config(config)
    table = cal_muscle.read(csv, cfg, units_ok)
    cal = cal_muscle.calibrate(table, cfg, drop_outliers, loss, f_scale)
    steps.done()
    f = cal.fit
    quality = f"fit RMS {f.rms:.3g} N over {len(cal.table)} rows{f.loss_note('N')}"
    src, sha = cal.table.source, cal.table.sha256
    ratio_half = f.interval("max_contraction") / cfg.muscle.nominal_length
    changes = [
        params_file.Change(
            "muscle",
            "kappa0",
            f"{f.value('kappa0'):.6g}",
            params_file.mark(src, sha, f"+-{f.interval('kappa0'):.3g} N/m^2 per muscle (95 %)", quality),
        ),
        params_file.Change(
            "muscle",
            "kappa1",
            f"{f.value('kappa1'):.6g}",
            params_file.mark(
                src, sha, f"+-{f.interval('kappa1'):.3g} N/(kPa m^2) per muscle (95 %)", quality
            ),
        ),
        params_file.Change(
            "muscle",
            "min_length_ratio",
            f"{cal.min_length_ratio:.6g}",
            params_file.mark(
                src, sha, f"+-{ratio_half:.3g} (95 %; Cmax {f.value('max_contraction'):.5g} m)", quality
            ),
        ),
    ]
    text = params_file.apply(
        params_file.base_text(config),
        changes,
        _header("muscle", src, sha, config, ["kappa0", "kappa1", "min_length_ratio"]),
    )
    toml_path = _write(out, text)
    parts = [cal.summary(), f"wrote {toml_path} (load it with --config)"]
    if figures:
        png = toml_path.parent / "muscle_fit.png"
        cal_muscle.plot(cal, png)
        parts.append(f"wrote {png}")
        steps.done()
    parts.append(table1_comparison(config, toml_path, steps))
    return "\n".join(parts)


def joint_command(
    csv: str | Path,
    joint: str,
    out: str | Path,
    config: str | Path | None = None,
    friction: bool = False,
    drop_outliers: bool = False,
    units_ok: bool = False,
    loss: str = "linear",
    f_scale: float | None = None,
    progress: Progress | None = None,
) -> str:
    """Fit ``joint``'s pulley radius and actuation range (and friction) to ``csv``; write
    ``out``/calibrated.toml. ``loss``/``f_scale``: least squares, or a robust loss with its
    margin [N m] (fit.LOSSES); ``progress(done, total)``: after each step (the fit, Table 1
    before and after)."""
    check_loss(loss, f_scale)
    steps = _Steps(progress, 3)
    cfg = load_config(config)
    table = cal_joint.read(csv, cfg, joint, units_ok)
    cal = cal_joint.calibrate(table, cfg, joint, friction, drop_outliers, loss, f_scale)
    steps.done()
    f = cal.fit
    src, sha = cal.table.source, cal.table.sha256
    quality = f"fit RMS {f.rms:.3g} N m over {len(cal.table)} rows{f.loss_note('N m')}"
    lo, hi = cal.actuation_range_deg
    changes = [
        params_file.Change(
            joint,
            "pulley_radius",
            f"{f.value('pulley_radius'):.6g}",
            params_file.mark(src, sha, f"+-{f.interval('pulley_radius'):.3g} m (95 %)", quality),
        ),
        params_file.Change(
            joint,
            "actuation_range_deg",
            f"[{lo:.6g}, {hi:.6g}]",
            params_file.mark(
                src,
                sha,
                f"+-[{math.degrees(f.interval('qmin')):.3g}, "
                f"{math.degrees(f.interval('qmax')):.3g}] deg (95 %)",
                quality,
            ),
        ),
    ]
    fitted = [f"{joint}.pulley_radius", f"{joint}.actuation_range_deg"]
    header = _header("joint", src, sha, config, fitted)
    if friction:
        header += (
            f"\nFriction band of {joint}: +-{abs(f.value('friction')):.4g} N m "
            "(not a model parameter: the planner does not use it)."
        )
    text = params_file.apply(params_file.base_text(config), changes, header)
    toml_path = _write(out, text)
    return "\n".join(
        [
            cal.summary(),
            f"wrote {toml_path} (load it with --config)",
            table1_comparison(config, toml_path, steps),
        ]
    )


def arm_command(
    csv: str | Path,
    arm: str,
    out: str | Path,
    config: str | Path | None = None,
    drop_outliers: bool = False,
    units_ok: bool = False,
    loss: str = "linear",
    f_scale: float | None = None,
    progress: Progress | None = None,
) -> str:
    """Fit the arm's four pulley radii to hand displacements under force increments in
    ``csv``; write ``out``/calibrated.toml (the parameter file's joints serve both arms).
    ``loss``/``f_scale``: least squares, or a robust loss with its margin [m] (fit.LOSSES);
    ``progress(done, total)``: after each step (the fit, Table 1 before and after)."""
    from exoserve.calibration import arm as cal_arm
    from exoserve.stiffness.exoskeleton import Exoskeleton

    check_loss(loss, f_scale)
    steps = _Steps(progress, 3)
    exo = Exoskeleton(load_config(config))
    table = cal_arm.read(csv, exo, units_ok)
    cal = cal_arm.calibrate(table, exo, arm, drop_outliers, loss, f_scale)
    steps.done()
    f = cal.fit
    src, sha = cal.table.source, cal.table.sha256
    quality = f"fit RMS {f.rms * 1e3:.3g} mm over {len(cal.table)} rows{f.loss_note('m')}"
    base = params_file.base_text(config)
    earlier = earlier_joint_radii(base)
    changes, replaced = [], []
    for name in cal.joint_names:
        r, half = f.value(f"pulley_radius.{name}"), f.interval(f"pulley_radius.{name}")
        interval = f"+-{half:.3g} m (95 %, arm fit)"
        if name in earlier:
            r0, half0, source = earlier[name]
            apart = abs(r - r0) / math.hypot(half, half0)
            interval = f"+-{half:.3g} m (95 %, arm fit; replaces {r0:g} +-{half0:.3g} m of the joint fit)"
            replaced.append(
                f"  {name}: the arm fit's pulley_radius {r:.6g} +- {half:.3g} m replaces the joint fit's "
                f"{r0:g} +- {half0:.3g} m (from {source}): {apart:.2g} of their combined 95 % half-widths "
                "apart"
                + ("" if apart <= 1.0 else "; they disagree: check both data sets before using either")
            )
        changes.append(
            params_file.Change(
                name, "pulley_radius", f"{r:.6g}", params_file.mark(src, sha, interval, quality)
            )
        )
    header = _header("arm", src, sha, config, [f"{n}.pulley_radius" for n in cal.joint_names])
    header += f"\nMeasured on the {arm} arm; the file's joints serve both arms."
    text = params_file.apply(base, changes, header)
    toml_path = _write(out, text)
    return "\n".join(
        [
            cal.summary(),
            *replaced,
            f"wrote {toml_path} (load it with --config)",
            table1_comparison(config, toml_path, steps),
        ]
    )


# The note params_file.mark gives a joint fit's pulley radius (an arm fit's says "arm fit").
_JOINT_FIT_RADIUS = re.compile(r"^CALIBRATED \S+ from (.+?) \(sha256 [0-9a-f]+\), \+-(\S+) m \(95 %\)")


def earlier_joint_radii(text: str) -> dict[str, tuple[float, float, str]]:
    """Joint name -> (pulley radius [m], its 95 % half-width [m], the data file's name) of
    each radius that a joint fit wrote into the parameter file's ``text``."""
    found = {}
    for (table, key), (value, note) in params_file.notes(text).items():
        m = _JOINT_FIT_RADIUS.match(note) if key == "pulley_radius" else None
        if m:
            found[table] = (float(value), float(m.group(2)), m.group(1))
    return found


def wearer_command(
    csv: str | Path,
    profile: str,
    arm: str,
    out: str | Path,
    config: str | Path | None = None,
    drop_outliers: bool = False,
    units_ok: bool = False,
    loss: str = "linear",
    f_scale: float | None = None,
    progress: Progress | None = None,
) -> str:
    """Fit the wearer ``profile``'s ``support`` [0, 1] to the holding torques [N m] in ``csv``
    measured on ``arm``; write ``out``/calibrated.toml. ``loss``/``f_scale``: least squares, or
    a robust loss with its margin [N m] (fit.LOSSES); ``progress(done, total)``: after the fit
    (its one step)."""
    from exoserve.calibration import wearer as cal_wearer

    check_loss(loss, f_scale)
    steps = _Steps(progress, 1)
    cfg = load_config(config)
    table = cal_wearer.read(csv, cfg, units_ok)
    cal = cal_wearer.calibrate(table, cfg, profile, arm, drop_outliers, loss, f_scale)
    steps.done()
    f = cal.fit
    src, sha = cal.table.source, cal.table.sha256
    quality = f"fit RMS {f.rms:.3g} N m over {len(cal.table)} rows{f.loss_note('N m')}"
    s, half = f.value("support"), f.interval("support")
    written = min(s, 1.0)
    interval = f"+-{half:.3g} (95 %)" + ("" if s <= 1.0 else f"; the fit {s:.4f}, within its interval of 1")
    changes = [
        params_file.Change(
            f"wearer.profiles.{profile}",
            "support",
            f"{written:.4g}",
            params_file.mark(src, sha, interval, quality),
        )
    ]
    header = _header("wearer", src, sha, config, [f"wearer.profiles.{profile}.support"])
    header += f"\nMeasured on the {arm} arm."
    text = params_file.apply(params_file.base_text(config), changes, header)
    toml_path = _write(out, text)
    return "\n".join([cal.summary(), f"wrote {toml_path} (load it with --config)"])
