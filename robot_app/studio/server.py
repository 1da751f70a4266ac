"""The studio's local HTTP + WebSocket server and its page (``static/``).

Same rules as the drawing pad, through the same functions (`robot_app.teleop.access`): bound
to 127.0.0.1 unless asked otherwise, every request carries the session's random token
(``?token=...``) or gets a 403 page saying what to do, a WebSocket upgrade is accepted only
from the page's own origin (its Origin must match the Host the page was served from, so a LAN
address or ``localhost`` works as well as the printed URL), and messages are bounded as the
pad's are.

The page sends pointer events in board metres and its buttons as small JSON messages; the
server hands each to `on_message` (the studio) and pushes, at `SEND_HZ`, the live pen and
ink, plus every "sticky" message the studio published since the page last heard (takes,
training progress, the field, the certificate, the run) and JPEG frames of the arm.
"""

import json
import logging
import secrets
import string
import threading
import time
from importlib import resources

import numpy as np
from websockets.exceptions import ConnectionClosed
from websockets.sync.server import serve

from robot_app.errors import UserError
from robot_app.teleop import access
from robot_app.teleop.web import MAX_MESSAGE_BYTES, _response, decode_message, shared_routes

SEND_HZ = 40.0  # state checks per second per page
STATIC = {"/": ("studio.html", "text/html; charset=utf-8"),
          "/studio.js": ("studio.js", "text/javascript; charset=utf-8"),
          "/studio.css": ("studio.css", "text/css; charset=utf-8")}


class _OneLine(logging.Formatter):
    def format(self, record) -> str:
        detail = f" ({record.exc_info[1]!r})" if record.exc_info else ""
        return f"studio server: {record.getMessage()}{detail}"

    def formatException(self, exc_info) -> str:
        return ""


def quiet_logger() -> logging.Logger:
    """The server's logger: a page that goes away mid-message (a closed tab) is one line, not a traceback."""
    logger = logging.getLogger("robot_app.studio.server")
    if not logger.handlers:
        handler = logging.StreamHandler()
        handler.setFormatter(_OneLine())
        logger.addHandler(handler)
        logger.setLevel(logging.WARNING)
        logger.propagate = False
    return logger


def visible_state(view) -> tuple:
    """What the page draws of a live view: pen and hand to 0.01 mm, the ink's length, the words."""
    return (tuple(np.round(view.pen_board_m, 5)), tuple(np.round(view.hand_board_m, 5)), view.recording,
            view.episode_id, len(view.ink_board_m), view.status)


class StudioServer:
    """Serves the studio page and its WebSocket (start with `start`, stop with `close`).

    Parameters
    ----------
    hello : callable () -> dict
        The first message to a new page (board size, skill, mode ...).
    on_message : callable (dict)
        Receives every JSON object a page sends (called in the page's thread).
    host, port : str, int
        Interface to bind (default loopback only) and port (0: a free one).
    camera : ViewProcess, optional
        Source of JPEG frames of the arm (``camera.frame``).
    """

    def __init__(self, hello, on_message, host: str = "127.0.0.1", port: int = 0, camera=None):
        self.hello, self.on_message, self.camera = hello, on_message, camera
        self.token = secrets.token_urlsafe(24)
        self.lock = threading.Lock()
        self.view = None
        self.sticky = {}  # kind -> (version, message): the latest of each kind, sent to every page
        self.version = 0
        self.files = {}  # route -> (bytes, content type) published by the studio (the field's image)
        try:
            self.server = serve(self._session, host, port, process_request=self._http, compression=None,
                                max_size=MAX_MESSAGE_BYTES, logger=quiet_logger())
        except OSError as e:
            raise UserError(f"--host {host} --port {port}: cannot listen ({e.strerror or e})")
        self.host, self.port = host, self.server.socket.getsockname()[1]
        self.thread = threading.Thread(target=self.server.serve_forever, name="robot_app-studio", daemon=True)

    def urls(self) -> list:
        """The links to print: the bound address, or for 0.0.0.0 each LAN address and localhost."""
        return access.page_urls(self.host, self.port, self.token)

    def start(self) -> None:
        self.thread.start()

    def close(self) -> None:
        self.server.shutdown()
        self.thread.join(timeout=2.0)

    # ----- what the studio publishes -----------------------------------------------------------
    def publish(self, kind: str, message: dict) -> None:
        """Send `message` (``type`` = `kind`) to every page now connected or connecting later."""
        with self.lock:
            self.version += 1
            self.sticky[kind] = (self.version, {"type": kind, **message})

    def publish_file(self, route: str, body: bytes, content_type: str) -> None:
        with self.lock:
            self.files[route] = (body, content_type)

    def show(self, view) -> None:
        with self.lock:
            self.view = view

    # ----- HTTP ------------------------------------------------------------------------------
    def _http(self, connection, request):
        answered, route = shared_routes(request, self.token, "the studio", self.camera)
        if answered:
            return route
        with self.lock:
            published = self.files.get(route)
        if published is not None:
            return _response(200, *published)
        if route in STATIC:
            name, kind = STATIC[route]
            body = resources.files("robot_app.studio").joinpath("static", name).read_text()
            if name.endswith(".html"):  # its own links carry the token too
                body = string.Template(body).substitute(token=self.token)
            return _response(200, body.encode(), kind)
        return _response(404, b"not found\n")

    # ----- WebSocket ---------------------------------------------------------------------------
    def _session(self, ws) -> None:
        sent_view, sent_ink, sent_version, sent_frame = None, (None, 0), 0, None
        period = 1.0 / SEND_HZ
        try:
            ws.send(json.dumps({"type": "hello", **self.hello()}))
            next_send = time.monotonic()
            while True:
                try:
                    self._receive(ws.recv(timeout=max(0.0, next_send - time.monotonic())))
                except TimeoutError:
                    pass
                if time.monotonic() < next_send:
                    continue
                next_send += period
                with self.lock:
                    view = self.view
                    news = sorted(v for v in self.sticky.values() if v[0] > sent_version)
                for version, message in news:
                    ws.send(json.dumps(message))
                    sent_version = max(sent_version, version)
                if view is not None and (seen := visible_state(view)) != sent_view:  # a resting arm: nothing sent
                    sent_ink = self._send_view(ws, view, sent_ink)
                    sent_view = seen
                frame = self.camera.frame if self.camera is not None else None
                if frame is not None and frame is not sent_frame:
                    ws.send(frame)
                    sent_frame = frame
        except ConnectionClosed:
            pass

    def _receive(self, text) -> None:
        message, _ = decode_message(text)  # bounded as the pad's: too deep, not JSON, not an object: ignored
        if message is not None:
            self.on_message(message)

    @staticmethod
    def _send_view(ws, view, sent_ink) -> tuple:
        episode, n = sent_ink
        if episode != view.episode_id or n > len(view.ink_board_m):
            n = 0
        ws.send(json.dumps({"type": "state", "t_s": view.t_s, "pen": view.pen_board_m.tolist(),
                            "hand": view.hand_board_m.tolist(), "recording": view.recording,
                            "episode_id": view.episode_id, "ink_from": n, "ink": view.ink_board_m[n:].tolist(),
                            "status": view.status}))
        return view.episode_id, len(view.ink_board_m)
