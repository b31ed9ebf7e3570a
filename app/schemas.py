"""What the API takes and gives, as pydantic models (they are the OpenAPI schema), and the helpers every
router shares to build them: refusals, downloads, a run's state, the edit history.

Units follow the library: world coordinates in mm (the calibration's world frame), pixels of the full image
(origin at the top-left pixel's centre), times in Unix seconds.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import TYPE_CHECKING, Annotated, Any, Literal
from urllib.parse import quote

from fastapi import Response
from pydantic import BaseModel, ConfigDict, Field

from voxeltrack.edits import EDIT_TYPES, MAX_FRAME, MAX_TRACK_ID, Edit, edit_to_json

if TYPE_CHECKING:
    from voxeltrack.io.journal import HistoryItem

    from .jobs import Job


class Problem(BaseModel):
    """Every refusal: one line that says what is wrong."""

    detail: str


class FieldProblem(BaseModel):
    loc: list[str] = Field(description="where: 'body', 'query' or 'path', then the field")
    msg: str
    type: str


class ValidationProblem(Problem):
    """A request that does not match the schema: the first problem as one line, then each one."""

    errors: list[FieldProblem] = []


def refusals(*statuses: int, described: dict[int, str] | None = None) -> dict[int | str, dict[str, Any]]:
    """A route's ``responses=``: each status answered with a ``Problem``, some with a description."""
    described = described or {}
    out: dict[int | str, dict[str, Any]] = {}
    for status in sorted({*statuses, *described}):
        out[status] = {"model": Problem, **({"description": described[status]} if status in described else {})}
    return out


def content_disposition(filename: str) -> str:
    """``attachment`` with ``filename`` as RFC 6266 has it: a plain ASCII fallback (no quotes, backslashes or
    control characters, which would end or break the header) and the exact name percent-encoded."""
    fallback = "".join(c if c.isascii() and c.isprintable() and c not in '"\\%' else "_" for c in filename)
    return f"attachment; filename=\"{fallback}\"; filename*=UTF-8''{quote(filename, safe='')}"


def download(data: bytes, media_type: str, filename: str) -> Response:
    """A file to save as ``filename``, never cached (exports follow the edits)."""
    return Response(
        data,
        media_type=media_type,
        headers={"Content-Disposition": content_disposition(filename), "Cache-Control": "no-store"},
    )


class JobOut(BaseModel):
    state: Literal["queued", "running", "done", "failed", "cancelled", "interrupted"]
    stage: str = Field(default="", description="the stage the run is in, as the pipeline names it")
    done: int = Field(default=0, description="steps of the current stage done")
    total: int = Field(default=0, description="steps of the current stage")
    error: str | None = Field(default=None, description="why a failed run failed, one line")
    created: float
    started: float | None = None
    finished: float | None = None
    pid: int | None = None
    warnings: list[str] = Field(
        default=[], description="one line each: the session's load warnings, and the run's own once it is done"
    )


def job_out(job: Job | None) -> JobOut | None:
    return None if job is None else JobOut(**dataclasses.asdict(job))


class CameraOut(BaseModel):
    """A camera as camera.py defines it: ``points_cam = R @ X + t`` (t in mm), OpenCV distortion."""

    name: str
    K: list[list[float]]
    R: list[list[float]]
    t: list[float]
    dist: list[float] = Field(description="k1 k2 p1 p2 k3")
    image_size: tuple[int, int] = Field(description="(W, H) pixels")
    center: list[float] = Field(description="camera centre, world mm")


class SpaceOut(BaseModel):
    center: list[float] = Field(description="world mm")
    size: list[float] = Field(description="mm along the space axes")
    shape: tuple[int, int, int]
    R_world_space: list[list[float]]


class SessionSummary(BaseModel):
    name: str
    cameras: list[str]
    num_frames: int
    has_results: bool
    job: JobOut | None = None
    error: str | None = Field(default=None, description="set when the session folder no longer loads")


class SessionDetail(SessionSummary):
    camera_params: list[CameraOut] = []
    space: SpaceOut | None = None
    has_images: bool = Field(default=False, description="whether views have images or videos to show")
    calibration_format: str | None = Field(
        default=None,
        description="the calibration format found: voxelpose, panoptic, 4d-association, opencv, toml, qualisys",
    )


class PersonView(BaseModel):
    """One person in one view: where its joints project and how much of it is hidden there."""

    joints: list[list[float] | None] = Field(description="(15,) pixel (u, v) or null where not in front")
    box: list[float] | None = Field(default=None, description="[u0, v0, u1, v1] px, null when not in view")
    weight: float | None = Field(default=None, description="Re-ID reliability in this view, 0..1")
    depth: float | None = Field(default=None, description="mean joint depth, mm")


class PersonOut(BaseModel):
    id: int = Field(description="track id after the edits; -1 for a pose no track holds")
    color: str = Field(description="the track's colour, #rrggbb (voxeltrack.overlay.track_rgb)")
    score: float
    joints: list[list[float]] = Field(description="(J, 3) world mm")
    continued: list[int] = Field(
        default_factory=list,
        description="joints this frame's evidence settled weakly that the track kept continuous (held at its "
        "prediction or snapped to a candidate joint: voxeltrack/continuity.py)",
    )
    views: list[PersonView] = Field(description="one per camera, in the session's camera order")


class PeakOut(BaseModel):
    position: list[float] = Field(description="world mm")
    score: float


class VoxelsOut(BaseModel):
    """The highest active voxels of the frame (at most ``limit``), as world-mm voxel centres."""

    total: int = Field(description="active voxels stored for this frame")
    positions: list[list[float]]
    values: list[float]
    joint: list[int] = Field(description="argmax joint of each voxel (skeleton.JOINTS order)")
    voxel_size: list[float] = Field(description="mm")


class FrameOut(BaseModel):
    frame: int
    cameras: list[str]
    people: list[PersonOut]
    peaks: list[PeakOut]
    voxels: VoxelsOut | None = None
    linking: dict = Field(default_factory=dict, description="the tracker's decisions in this frame")


class TrackOut(BaseModel):
    id: int
    color: str = Field(description="the track's colour, #rrggbb (voxeltrack.overlay.track_rgb)")
    first_frame: int
    last_frame: int
    num_frames: int
    mean_score: float


# Bounds of the ids and frames an edit names (voxeltrack.edits enforces the same): a number out of range is
# a 422 here, never an int64 that wraps.
TrackId = Annotated[int, Field(ge=-MAX_TRACK_ID, le=MAX_TRACK_ID, description="an existing track's id")]
NewId = Annotated[int, Field(ge=0, le=MAX_TRACK_ID)]
FrameNo = Annotated[int, Field(ge=-MAX_FRAME, le=MAX_FRAME)]


class _EditModel(BaseModel):
    # A misspelt field must be an error: silently dropping "from" would turn a partial delete into a whole one.
    model_config = ConfigDict(extra="forbid")


class RelabelIn(_EditModel):
    op: Literal["relabel"]
    track_id: TrackId
    new_id: NewId
    from_frame: FrameNo | None = None
    to_frame: FrameNo | None = None


class SwapIn(_EditModel):
    op: Literal["swap"]
    id_a: NewId
    id_b: NewId
    from_frame: FrameNo | None = None
    to_frame: FrameNo | None = None


class MergeIn(_EditModel):
    op: Literal["merge"]
    keep_id: NewId
    other_id: TrackId


class SplitIn(_EditModel):
    op: Literal["split"]
    track_id: TrackId
    at_frame: FrameNo
    new_id: NewId | None = None


class DeleteIn(_EditModel):
    op: Literal["delete"]
    track_id: TrackId
    from_frame: FrameNo | None = None
    to_frame: FrameNo | None = None


EditIn = Annotated[RelabelIn | SwapIn | MergeIn | SplitIn | DeleteIn, Field(discriminator="op")]


def edit_of(body: RelabelIn | SwapIn | MergeIn | SplitIn | DeleteIn) -> Edit:
    """The library's edit a validated request body describes (the models mirror ``voxeltrack.edits``' records
    field for field, and their bounds are the ones ``edit_from_json`` checks)."""
    return EDIT_TYPES[body.op](**body.model_dump(exclude={"op"}))


class HistoryEntry(BaseModel):
    seq: int = Field(description="the journal line that made the edit")
    edit: dict = Field(description="the edit as the journal stores it ({op, ...})")
    description: str
    time: str = Field(description="ISO 8601, UTC")
    undone: bool = Field(description="undone: redo would bring it back")


class HistoryOut(BaseModel):
    entries: list[HistoryEntry] = Field(description="the edits in force, oldest first, then the undone ones")
    can_undo: bool
    can_redo: bool


def history_out(items: Sequence[HistoryItem]) -> HistoryOut:
    entries = [
        HistoryEntry(seq=i.seq, edit=edit_to_json(i.edit), description=i.description, time=i.time, undone=i.undone)
        for i in items
    ]
    return HistoryOut(
        entries=entries,
        can_undo=any(not e.undone for e in entries),
        can_redo=any(e.undone for e in entries),
    )


class ViewerOut(BaseModel):
    available: bool
    port: int | None = None
    client_url: str = Field(description="the viser client page served by this app (add ?websocket=...)")


class ViewerClientOut(BaseModel):
    """A browser connected to the 3D scene, with its own session, frame and selection."""

    client_id: int
    session: str | None
    frame: int
    selected: int | None
    camera_position: list[float] = Field(description="scene units (m, space frame)")
    camera_wxyz: list[float]
    camera_fov: float = Field(description="vertical, radians")
    image_size: tuple[int, int] = Field(description="(W, H) css pixels of the client's canvas")


class ReviewOut(BaseModel):
    """The review queue: flags most severe first (``voxeltrack.review.Flag`` with its ``status``)."""

    flags: list[dict[str, Any]]
    counts: dict[str, int]


class FocusIn(BaseModel):
    frame: int
    tracks: list[int] = Field(default_factory=list)
    tab: str = Field(default="", description="the page's tab token, as written to the scene; empty: every client")
