"""Edits: identity corrections of the tracks (relabel, swap, merge, split, delete), undo, redo, history."""

from __future__ import annotations

from fastapi import APIRouter

from voxeltrack.edits import edit_from_json, edit_to_json

from ..deps import AppState
from ..schemas import EditIn, HistoryEntry, HistoryOut, Problem

router = APIRouter(prefix="/api/sessions/{name}/edits", tags=["edits"])
_REFUSALS: dict[int | str, dict] = {
    404: {"model": Problem},
    409: {"model": Problem, "description": "the edit does not apply (e.g. it would give two people one id)"},
}


def history(state: AppState, name: str) -> HistoryOut:
    items = state.corrections.history(name)
    entries = [
        HistoryEntry(seq=i.seq, edit=edit_to_json(i.edit), description=i.description, time=i.time, undone=i.undone)
        for i in items
    ]
    return HistoryOut(
        entries=entries,
        can_undo=any(not e.undone for e in entries),
        can_redo=any(e.undone for e in entries),
    )


@router.get("", response_model=HistoryOut, responses=_REFUSALS)
def list_edits(name: str, state: AppState) -> HistoryOut:
    return history(state, name)


@router.post("", response_model=HistoryOut, responses=_REFUSALS)
def post_edit(name: str, edit: EditIn, state: AppState) -> HistoryOut:
    """Apply an edit to the corrected tracks and journal it; 409 with the reason when it does not apply."""
    state.corrections.edit(name, edit_from_json(edit.model_dump(exclude_none=True)))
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
