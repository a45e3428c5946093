"""Figures of the gymnastics experiment (matplotlib, Agg backend): Figure 7 and stiffness vs point."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from exoserve.errors import require_matplotlib
from exoserve.experiments.gymnastics_report import CASE_LABELS, CASES, Report

COLOURS = {"a": "tab:blue", "b": "tab:green", "c": "tab:red"}
FIGSIZE = (10.0, 8.0)  # inches
DPI = 110
# Largest ellipsoid semi-axis drawn [m]; every ellipsoid in a figure shares the scale.
ELLIPSOID_SIZE = 0.12


def _plt():
    plt = require_matplotlib()

    return plt


def draw_figure7(report: Report, path: Path) -> Path:
    """Arm poses (links as lines), band hand -> anchor, and the stiffness ellipsoids of cases
    (a), (b), (c) at the hand: semi-axes along the principal axes, of length proportional to
    log10(principal stiffness / 1 N/m). (Linear lengths would draw needles: along the forearm
    the stiffness is ~100x the others.)"""
    plt = _plt()
    fig = plt.figure(figsize=FIGSIZE, dpi=DPI)
    ax = fig.add_subplot(projection="3d")
    anchor = np.array(report.scene.anchor)
    k_max = max(max(p.cases[c].ellipsoid_stiffness) for p in report.points for c in CASES)
    scale = ELLIPSOID_SIZE / np.log10(max(k_max, 10.0))
    u, v = np.meshgrid(np.linspace(0, 2 * np.pi, 28), np.linspace(0, np.pi, 14))
    sphere = np.stack([np.cos(u) * np.sin(v), np.sin(u) * np.sin(v), np.cos(v)], axis=-1)
    for i, p in enumerate(report.points):
        pts = np.array(p.joints)
        ax.plot(
            pts[:, 0],
            pts[:, 1],
            pts[:, 2],
            "-o",
            color="0.25",
            lw=2.5,
            ms=3,
            label="arm (links)" if i == 0 else None,
        )
        ax.plot(
            [p.hand[0], anchor[0]],
            [p.hand[1], anchor[1]],
            [p.hand[2], anchor[2]],
            "--",
            color="tab:orange",
            lw=1.2,
            label="rubber band" if i == 0 else None,
        )
        ax.text(*p.hand, f"  {i}", fontsize=9)
        for c in CASES:
            r = p.cases[c]
            axes = np.array(r.ellipsoid_axes)  # rows: unit principal axes
            radii = scale * np.log10(np.maximum(np.array(r.ellipsoid_stiffness), 1.0))
            surf = (sphere * radii) @ axes + np.array(p.hand)
            ax.plot_wireframe(
                surf[..., 0],
                surf[..., 1],
                surf[..., 2],
                color=COLOURS[c],
                lw=0.5,
                alpha=0.55,
                rstride=2,
                cstride=2,
                label=CASE_LABELS[c] if i == 0 else None,
            )
    ax.scatter(*anchor, color="tab:orange", s=40, marker="^", label="band anchor N")
    ax.set_xlabel("x [m] (forward)")
    ax.set_ylabel("y [m] (left)")
    ax.set_zlabel("z [m] (up)")
    ax.set_title(
        f"Natural stiffness ellipsoids along the trajectory ({report.scene.arm} arm, "
        f"band {report.scene.band_stiffness:g} N/m)\nellipsoid semi-axes ∝ log10(principal "
        f"stiffness / 1 N/m); {ELLIPSOID_SIZE} m = {k_max:.0f} N/m"
    )
    _equal_axes(ax, np.vstack([np.array(p.joints) for p in report.points] + [anchor[None]]))
    ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def draw_along_band(report: Report, path: Path) -> Path:
    """Stiffness along the band [N/m] per point for the three cases, and the band's own."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8.0, 5.0), dpi=DPI)
    idx = [p.index for p in report.points]
    for c in CASES:
        ax.plot(
            idx, [p.cases[c].along_band for p in report.points], "-o", color=COLOURS[c], label=CASE_LABELS[c]
        )
    ax.axhline(
        report.scene.band_stiffness,
        color="tab:orange",
        ls="--",
        label=f"band stiffness {report.scene.band_stiffness:g} N/m",
    )
    ax.set_yscale("log")
    ax.set_xticks(idx)
    ax.set_xlabel("trajectory point")
    ax.set_ylabel("stiffness along the band [N/m]")
    ax.set_title("Natural stiffness along the band: reachable range and plan")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def _equal_axes(ax, pts: np.ndarray) -> None:
    centre = (pts.max(axis=0) + pts.min(axis=0)) / 2
    half = (pts.max(axis=0) - pts.min(axis=0)).max() / 2 + ELLIPSOID_SIZE
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_zlim(centre[2] - half, centre[2] + half)
