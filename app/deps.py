"""What every route shares: the app's state, handed to routes as a typed dependency."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Annotated

from fastapi import Depends, Request

from voxeltrack.io.results import RunMeta

from .corrections import Corrections
from .errors import NotFound
from .frame_view import FrameView, frame_view
from .images import FrameImages
from .jobs import JobRunner
from .reviews import Reviews
from .settings import Settings
from .workspace import Workspace

if TYPE_CHECKING:  # the scene imports viser, which an app without a scene never needs
    from .scene import SceneServer


@dataclass
class State:
    """The one object behind an app: settings, the sessions folder, the runs, the 3D scene (if any)."""

    settings: Settings
    workspace: Workspace
    jobs: JobRunner
    corrections: Corrections
    frame_images: FrameImages
    reviews: Reviews
    scene: SceneServer | None = None  # None when the app runs without one
    # Called with a session's name whenever its results or tracks change (a run ended, an edit, a delete),
    # so that views of it (the 3D scene) refresh.
    listeners: list[Callable[[str], None]] = field(default_factory=list)

    def notify_changed(self, name: str) -> None:
        for listener in list(self.listeners):
            listener(name)

    def frame(self, name: str, frame: int) -> tuple[FrameView, RunMeta]:
        """Frame ``frame`` of session ``name`` after corrections, and the run's ``RunMeta``."""
        results = self.workspace.results(name)
        try:
            record = results.frame(frame)
        except KeyError:
            raise NotFound(f"session {name!r} has no frame {frame} (frames 0 to {results.num_frames - 1})") from None
        tracks = self.corrections.tracks(name)
        i = tracks.position(frame)
        return frame_view(record, tracks.frames[i] if i is not None else None), results.meta


def get_state(request: Request) -> State:
    return request.app.state.voxeltrack


AppState = Annotated[State, Depends(get_state)]
