"""Scene nodes a client keeps across frames and updates in place: creating a viser node costs far more than
updating one, and people rarely come and go between frames."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Literal

import numpy as np
import viser

from .scene_draw import SPHERE_FACES, SPHERE_VERTICES

LabelAnchor = Literal["top-center", "bottom-center"]


class SpherePool:
    """A batched mesh of spheres: updated in place while the count stays, rebuilt when it changes."""

    def __init__(
        self,
        scene: viser.SceneApi,
        name: str,
        *,
        on_click: Callable[[Any], None] | None = None,
        opacity: float | None = None,
    ) -> None:
        self.scene, self.name, self.on_click, self.opacity = scene, name, on_click, opacity
        self.handle: viser.BatchedMeshHandle | None = None
        self.count = -1

    def show(self, positions: np.ndarray, radii: np.ndarray, colors: np.ndarray) -> None:
        n = positions.shape[0]
        if n == 0:
            if self.handle is not None:
                self.handle.visible = False
            return
        if self.handle is not None and n == self.count:
            self.handle.batched_positions = positions
            self.handle.batched_scales = radii
            self.handle.batched_colors = colors
            self.handle.visible = True
            return
        self.handle = self.scene.add_batched_meshes_simple(
            self.name,
            SPHERE_VERTICES,
            SPHERE_FACES,
            batched_wxyzs=np.tile(np.array([1.0, 0.0, 0.0, 0.0], np.float32), (n, 1)),
            batched_positions=positions,
            batched_scales=radii,
            batched_colors=colors,
            opacity=self.opacity,
            lod="off",
            cast_shadow=False,
            receive_shadow=False,
        )
        self.count = n
        if self.on_click is not None:
            self.handle.on_click(self.on_click)

    def clear(self) -> None:
        if self.handle is not None:
            self.handle.remove()
        self.handle, self.count = None, -1


class LabelPool:
    """Text labels: reused (text and position updated), the unused ones hidden."""

    def __init__(self, scene: viser.SceneApi, prefix: str, *, anchor: LabelAnchor, font_scale: float = 1.0) -> None:
        self.scene, self.prefix, self.anchor, self.font_scale = scene, prefix, anchor, font_scale
        self.handles: list[viser.LabelHandle] = []

    def show(self, texts: tuple[str, ...], positions: np.ndarray) -> None:
        for k, (text, position) in enumerate(zip(texts, positions, strict=True)):
            if k < len(self.handles):
                h = self.handles[k]
                if h.text != text:  # each assignment is a message: send only what changed
                    h.text = text
                h.position = position
                h.visible = True
            else:
                self.handles.append(
                    self.scene.add_label(
                        f"{self.prefix}_{k}",
                        text,
                        position=position,
                        anchor=self.anchor,
                        font_screen_scale=self.font_scale,
                    )
                )
        for h in self.handles[len(texts) :]:
            h.visible = False

    def clear(self) -> None:
        for h in self.handles:
            h.remove()
        self.handles = []
