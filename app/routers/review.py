"""Review: the queue of moments most likely to be wrong, applying a flag's fix, dismissing it, the log."""

from __future__ import annotations

import json

from fastapi import APIRouter, Response

from ..deps import AppState
from ..schemas import FocusIn, ReviewOut, download, refusals

router = APIRouter(prefix="/api/sessions/{name}", tags=["review"])
_REFUSALS = refusals(
    404,
    described={
        409: "the flag suggests no edit, or its edit does not apply",
        422: "review.json of the session is damaged",
    },
)


def _queue(state: AppState, name: str) -> ReviewOut:
    flags = state.reviews.listing(name)
    counts = {s: sum(f["status"] == s for f in flags) for s in ("open", "applied", "dismissed")}
    return ReviewOut(flags=flags, counts=counts)


@router.get("/review", response_model=ReviewOut, responses=_REFUSALS)
def review_queue(name: str, state: AppState) -> ReviewOut:
    """Every flag of the corrected tracks, most severe first, each with its status (open, applied, dismissed)."""
    return _queue(state, name)


@router.post("/review/{flag_id}/apply", response_model=ReviewOut, responses=_REFUSALS)
def apply_flag(name: str, flag_id: str, state: AppState) -> ReviewOut:
    """Apply the flag's suggested edit through the journal (undo takes it back) and mark it applied."""
    state.reviews.apply(name, flag_id)
    state.notify_changed(name)
    return _queue(state, name)


@router.post("/review/{flag_id}/dismiss", response_model=ReviewOut, responses=_REFUSALS)
def dismiss_flag(name: str, flag_id: str, state: AppState) -> ReviewOut:
    state.reviews.dismiss(name, flag_id)
    return _queue(state, name)


@router.post("/review/{flag_id}/reopen", response_model=ReviewOut, responses=_REFUSALS)
def reopen_flag(name: str, flag_id: str, state: AppState) -> ReviewOut:
    """Forget that the flag was dismissed (or applied)."""
    state.reviews.reopen(name, flag_id)
    return _queue(state, name)


@router.post("/review/focus", status_code=204, responses=_REFUSALS)
def focus(name: str, body: FocusIn, state: AppState) -> Response:
    """Move the 3D scene of the page's tab (``tab``, as the page told the scene) to a frame, tracks highlighted."""
    if state.scene is not None:
        state.scene.focus(name, body.tab, body.frame, tuple(body.tracks))
    return Response(status_code=204)


@router.get(
    "/exports/review.json", response_class=Response, responses={200: {"content": {"application/json": {}}}, **_REFUSALS}
)
def export_review_log(name: str, state: AppState) -> Response:
    """The review log: which flags were applied, dismissed, or left open."""
    return download(json.dumps(state.reviews.log(name), indent=1).encode(), "application/json", f"{name}-review.json")
