"""The 3D scene: a viser server in the app's process, one independent view per browser client.

Each client (a browser tab's viser page) has its own session, frame, selection and GUI, built on its
``ClientHandle`` (``client.scene``, ``client.gui``), so two people can scrub the same session apart. The web
page tells the scene which session to open through the browser's localStorage (the viser page is served by
the app, so it shares the page's origin): the page writes ``viser-user:voxeltrack.session`` and the scene
reads it with ``client.local_storage`` on connect; the scene writes back the frame and the selected track,
which the page follows (``storage`` events).

Joints are sphere instances of one batched mesh, because viser's point clouds and line segments cannot be
clicked: a click reports ``instance_index``, instance i is person ``i // J`` of the frame drawn.
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time

import rich
import viser

from voxeltrack.edits import Edit
from voxeltrack.tracks import Tracks

from .errors import AppError
from .scene_client import ClientScene
from .scene_guard import guarded_viser_server
from .schemas import ViewerClientOut
from .security import Guard

log = logging.getLogger("voxeltrack.scene")


class SceneServer:
    """The viser server and the per-client views. ``port`` is the port viser really got."""

    def __init__(self, state, *, host: str, port: int, guard: Guard) -> None:
        self.state = state
        # viser prints a banner with its URLs while it starts (rich, to stdout, whatever ``verbose`` says): a
        # port without the app's token that nobody should open. The capture is rich's and per thread, so it
        # swallows only what this constructor prints.
        with rich.get_console().capture():
            self.server = guarded_viser_server(
                guard, host=host, port=port, app_port=state.settings.port, label="VoxelTrack", verbose=False
            )
        # viser silently moves on to the next free port when this one is taken: use the one it got.
        self.port = self.server.get_port()
        self.server.gui.configure_theme(show_share_button=False, control_width="medium", show_logo=False)
        self.server.scene.set_up_direction("+z")
        self._lock = threading.Lock()
        self.clients: dict[int, ClientScene] = {}
        self.server.on_client_connect(self._connect)
        self.server.on_client_disconnect(self._disconnect)

    def _connect(self, client: viser.ClientHandle) -> None:
        wanted = tab = None
        with contextlib.suppress(RuntimeError, TimeoutError):
            wanted = client.local_storage.get_item("voxeltrack.session", timeout=3.0)
            # The page's tab token, so the review panel can move its own tab's scene (and no other).
            tab = client.local_storage.get_item("voxeltrack.tab", timeout=3.0)
        view = ClientScene(self, client)
        view.tab = tab or ""
        with self._lock:
            self.clients[client.client_id] = view
        try:
            view.open(wanted)
        except Exception:  # a broken session must not leave the client without a GUI
            log.exception("opening session %r for client %d", wanted, client.client_id)

    def _disconnect(self, client: viser.ClientHandle) -> None:
        with self._lock:
            view = self.clients.pop(client.client_id, None)
        if view is not None:
            view.close()

    def session_changed(self, name: str) -> None:
        """A session's results or tracks changed (run ended, edit, delete): redraw the clients showing it and
        refresh every client's list of sessions."""
        with self._lock:
            views = list(self.clients.values())
        for view in views:
            try:
                view.session_changed(name)
            except AppError:
                pass
            except Exception:
                log.exception("refreshing client %d", view.client.client_id)

    def edited(self, name: str, edit: Edit, tracks: Tracks) -> None:
        """An identity edit made ``tracks`` of session ``name``: the clients showing it move their selection
        with it (``edits.followed_selection``), before ``session_changed`` redraws them."""
        with self._lock:
            views = [v for v in self.clients.values() if v.session == name]
        for view in views:
            view.follow(edit, tracks)

    def focus(self, name: str, tab: str, frame: int, tracks: tuple[int, ...]) -> None:
        """Move the clients of tab ``tab`` (every client when empty) that show ``name`` to ``frame``, with
        ``tracks`` highlighted."""
        with self._lock:
            views = [v for v in self.clients.values() if v.session == name and (not tab or v.tab == tab)]
        for view in views:
            view.focus(frame, tracks)

    def client_states(self) -> list[ViewerClientOut]:
        with self._lock:
            views = list(self.clients.values())
        out = []
        for v in views:
            cam = v.client.camera
            try:
                position, wxyz, fov = cam.position.tolist(), cam.wxyz.tolist(), float(cam.fov)
                size = (int(cam.image_width), int(cam.image_height))
            except AssertionError:  # no camera message from the browser yet
                position, wxyz, fov, size = [0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0], 0.0, (0, 0)
            out.append(
                ViewerClientOut(
                    client_id=v.client.client_id,
                    session=v.session,
                    frame=v.frame,
                    selected=v.selected,
                    camera_position=position,
                    camera_wxyz=wxyz,
                    camera_fov=fov,
                    image_size=size,
                )
            )
        return out

    def wait_for_client(self, *, timeout: float) -> ClientScene | None:
        """The newest client that has drawn a frame, waiting up to ``timeout`` s (tests, benchmark)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self._lock:
                ready = [v for v in self.clients.values() if v.frames_drawn > 0]
            if ready:
                return max(ready, key=lambda v: v.client.client_id)
            time.sleep(0.05)
        return None

    def stop(self) -> None:
        with self._lock:
            views = list(self.clients.values())
            self.clients.clear()
        for view in views:
            view.close()
        self.server.stop()
