"""The GUI panel of one client of the 3D scene: the widgets and what they say. It only builds them and reads
them; ``scene_client.ClientScene`` wires their callbacks and acts on them.

The panel picks the session and frame, says what to draw, and shows the track a click on a skeleton selected.
It has no identity edits: those are the page's (its Tracks panel, with the history and the review queue, over
the same API), which follows the scene's selection, so there is one set of edit controls, not two."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TypeVar

import viser

from voxeltrack.skeleton import JOINTS

NO_SESSION = "(no session with results)"
SELECT_HINT = "Click a skeleton to select its track; edit it in the page's Tracks panel."
T = TypeVar("T")


def set_value(handle: viser.GuiInputHandle[T], value: T) -> None:
    """``handle.value = value``, which sends it to the client and fires the handle's ``on_update``. mypy reads
    viser 1.1.1's ``value`` as read-only (the setter sits on a generic base), so the panel's assignments
    go through here."""
    handle.value = value  # type: ignore[misc]


@dataclass(frozen=True)
class ShowOptions:
    """What the panel's "Show" folder asks the scene to draw."""

    voxels: str  # "max", "off", or a joint name of ``skeleton.JOINTS``
    voxel_min: float  # voxels below this value are not drawn
    peaks: bool
    pictures: bool  # the views and their occlusion masks in the camera frustums

    @property
    def voxel_joint(self) -> int | None:
        """The joint whose voxels are drawn, or None for all of them (coloured by their maximum)."""
        return None if self.voxels == "max" else JOINTS.index(self.voxels)


@dataclass(frozen=True)
class ScenePanel:
    """The handles of the panel's widgets, by folder."""

    session: viser.GuiDropdownHandle[str]
    # Frame
    frame: viser.GuiSliderHandle[int]
    prev: viser.GuiButtonHandle
    play: viser.GuiButtonHandle
    next: viser.GuiButtonHandle
    # Show
    voxels: viser.GuiDropdownHandle[str]
    voxel_min: viser.GuiSliderHandle[float]
    peaks: viser.GuiCheckboxHandle
    pictures: viser.GuiCheckboxHandle
    # Selected track
    selection: viser.GuiMarkdownHandle
    status: viser.GuiMarkdownHandle  # why a click or a frame could not be shown

    def show(self) -> ShowOptions:
        return ShowOptions(
            voxels=str(self.voxels.value),
            voxel_min=float(self.voxel_min.value),
            peaks=bool(self.peaks.value),
            pictures=bool(self.pictures.value),
        )

    def show_widgets(self) -> tuple[viser.GuiInputHandle, ...]:
        """The widgets whose change redraws the frame."""
        return (self.voxels, self.voxel_min, self.peaks, self.pictures)


def build_panel(gui: viser.GuiApi, sessions: tuple[str, ...]) -> ScenePanel:
    """The panel, in ``gui`` (a client's), offering ``sessions`` to pick from."""
    session = gui.add_dropdown("Session", options=sessions, hint="sessions with results")
    with gui.add_folder("Frame"):
        frame = gui.add_slider("Frame", min=0, max=1, step=1, initial_value=0)
        prev = gui.add_button("Step back", icon=viser.Icon.PLAYER_TRACK_PREV)
        play = gui.add_button("Play", icon=viser.Icon.PLAYER_PLAY)
        next_ = gui.add_button("Step", icon=viser.Icon.PLAYER_TRACK_NEXT)
    with gui.add_folder("Show"):
        voxels = gui.add_dropdown("Voxels", options=("max", "off", *JOINTS), initial_value="max")
        voxel_min = gui.add_slider("Voxel min", min=0.15, max=1.0, step=0.05, initial_value=0.3)
        peaks = gui.add_checkbox("Root peaks", initial_value=True)
        pictures = gui.add_checkbox("Views and occlusion", initial_value=True)
    with gui.add_folder("Selected track"):
        selection = gui.add_markdown(SELECT_HINT)
        status = gui.add_markdown("")
    return ScenePanel(
        session=session,
        frame=frame,
        prev=prev,
        play=play,
        next=next_,
        voxels=voxels,
        voxel_min=voxel_min,
        peaks=peaks,
        pictures=pictures,
        selection=selection,
        status=status,
    )
