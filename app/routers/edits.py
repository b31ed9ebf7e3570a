"""Edits: identity corrections of the tracks (relabel, swap, merge, split, delete), undo, redo, history."""

from __future__ import annotations

from fastapi import APIRouter

from ..deps import AppState
from ..schemas import EditIn, HistoryOut, edit_of, history_out, refusals

router = APIRouter(prefix="/api/sessions/{name}/edits", tags=["edits"])
_REFUSALS = refusals(404, described={409: "the edit does not apply (e.g. it would give two people one id)"})


def history(state: AppState, name: str) -> HistoryOut:
    return history_out(state.corrections.history(name))


@router.get("", response_model=HistoryOut, responses=_REFUSALS)
def list_edits(name: str, state: AppState) -> HistoryOut:
    return history(state, name)


@router.post("", response_model=HistoryOut, responses=_REFUSALS)
def post_edit(name: str, edit: EditIn, state: AppState) -> HistoryOut:
    """Apply an edit to the corrected tracks and journal it; 409 with the reason when it does not apply."""
    applied = edit_of(edit)
    tracks = state.corrections.edit(name, applied)
    if state.scene is not None:  # its clients' selection follows the track, as the page's does
        state.scene.edited(name, applied, tracks)
    state.notify_changed(name)
    return history(state, name)


@router.post("/undo", response_model=HistoryOut, responses=_REFUSALS)
def undo(name: str, state: AppState) -> HistoryOut:
    state.corrections.undo(name)
    state.notify_changed(name)
    return history(state, name)


@router.post("/redo", response_model=HistoryOut, responses=_REFUSALS)
def redo(name: str, state: AppState) -> HistoryOut:
    state.corrections.redo(name)
    state.notify_changed(name)
    return history(state, name)
