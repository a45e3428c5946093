"""One arm's drawn things in the viewer's 3-D scene: the hand, the band to its anchor, the
stiffness ellipsoid and its axes (viser nodes under ``/<arm>``).

Nodes are made once, then only their properties change (making a node costs about 1 ms of
viser's bookkeeping). :meth:`ArmScene.grey` draws them in grey, for a plan that is stale (live
mode: no client has planned for a while). Positions in metres, robot base frame.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import viser

from exoserve.viewer import view_model

# Colours (RGB 0-255) of the live drawing and of a stale one.
HAND = (30, 30, 30)
BAND = (220, 120, 0)
ELLIPSOID = (40, 120, 230)
AXES = ((220, 40, 40), (40, 160, 40), (40, 40, 220))
STALE = (150, 150, 150)
ELLIPSOID_OPACITY, STALE_OPACITY = 0.45, 0.2


class ArmScene:
    """The scene nodes of one arm (``arm``: ``right`` or ``left``)."""

    def __init__(self, scene: viser.SceneApi, arm: str) -> None:
        self.scene = scene
        self.arm = arm
        self.nodes: dict[str, Any] = {}
        self.stale = False

    def draw(
        self, hand: np.ndarray, anchor: np.ndarray | None, mesh: view_model.EllipsoidMesh | None
    ) -> None:
        """The hand at ``hand`` [m], the band to ``anchor`` [m] (None: no band), the ellipsoid
        ``mesh`` (None: none, the equilibrium is unstable)."""
        nodes, arm = self.nodes, self.arm
        if "hand" not in nodes:
            nodes["hand"] = self.scene.add_icosphere(f"/{arm}/hand", radius=0.02, color=HAND)
            nodes["anchor"] = self.scene.add_icosphere(f"/{arm}/anchor", radius=0.015, color=BAND)
            nodes["band"] = self.scene.add_line_segments(
                f"/{arm}/band",
                points=np.zeros((1, 2, 3), np.float32),
                colors=BAND,
                thickness=4.0,
                thickness_units="screen",
            )
        nodes["hand"].position = tuple(hand)
        nodes["band"].visible = nodes["anchor"].visible = anchor is not None
        if anchor is not None:
            nodes["anchor"].position = tuple(anchor)
            nodes["band"].points = np.array([[hand, anchor]], dtype=np.float32)
        if mesh is None:
            for key in ("ellipsoid", "axes"):
                if key in nodes:
                    nodes[key].visible = False
        else:
            self._ellipsoid(hand, mesh)
        self.grey(self.stale)

    def _ellipsoid(self, hand: np.ndarray, mesh: view_model.EllipsoidMesh) -> None:
        nodes = self.nodes
        ends = np.array(
            [[hand - s * a, hand + s * a] for s, a in zip(mesh.semi_axes, mesh.axes, strict=True)], np.float32
        )
        if "ellipsoid" not in nodes:
            nodes["ellipsoid"] = self.scene.add_mesh_simple(
                f"/{self.arm}/ellipsoid",
                vertices=mesh.vertices.astype(np.float32),
                faces=mesh.faces,
                color=ELLIPSOID,
                opacity=ELLIPSOID_OPACITY,
            )
            nodes["axes"] = self.scene.add_line_segments(
                f"/{self.arm}/ellipsoid_axes",
                points=ends,
                colors=_axes_colors(False),
                thickness=3.0,
                thickness_units="screen",
            )
        else:
            nodes["ellipsoid"].vertices = mesh.vertices.astype(np.float32)
            nodes["axes"].points = ends
        nodes["ellipsoid"].visible = nodes["axes"].visible = True

    def grey(self, stale: bool) -> None:
        """Draw the arm's things in grey (``stale``) or in their colours."""
        self.stale = stale
        nodes = self.nodes
        if "hand" in nodes:
            nodes["anchor"].color = STALE if stale else BAND
            nodes["band"].colors = np.array([[STALE if stale else BAND] * 2], dtype=np.uint8)
        if "ellipsoid" in nodes:
            nodes["ellipsoid"].color = STALE if stale else ELLIPSOID
            nodes["ellipsoid"].opacity = STALE_OPACITY if stale else ELLIPSOID_OPACITY
            nodes["axes"].colors = _axes_colors(stale)


def _axes_colors(stale: bool) -> np.ndarray:
    """(3, 2, 3) colours of the ellipsoid's three axes (both ends of each)."""
    rows = [[STALE] * 2] * 3 if stale else [[c] * 2 for c in AXES]
    return np.array(rows, dtype=np.uint8)
