"""The browser drawing pad: a local HTTP + WebSocket server and its page (``static/``).

`WebPad` is a teleop front end. It serves the page and a WebSocket on one port (bound to
127.0.0.1 unless asked otherwise); every request must carry the session's random token
(``?token=...``) or gets 403, and a WebSocket upgrade from another Origin gets 403 too. The
page sends pointer events in board coordinates and button commands; the server pushes the
measured pen, the ink of the episode in progress and the recording state at the display
rate, and JPEG frames of the arm from the camera view when there are new ones.

A tab closed while recording keeps the episode: after `TAB_GONE_S` without a connected page
the episode in progress is saved as a partial.
"""

import hmac
import json
import math
import queue
import secrets
import string
import threading
import time
from importlib import resources
from urllib.parse import parse_qs, urlsplit

from websockets.datastructures import Headers
from websockets.exceptions import ConnectionClosed
from websockets.http11 import Response
from websockets.sync.server import serve

from robot_app.errors import UserError
from robot_app.teleop import core

TAB_GONE_S = 10.0  # an episode in progress with no page connected this long is saved as a partial, s
SEND_HZ = 40.0  # state checks per second per page; a state is sent when the view changed (33 Hz)
STATIC = {"/": ("pad.html", "text/html; charset=utf-8"), "/pad.js": ("pad.js", "text/javascript; charset=utf-8"),
          "/pad.css": ("pad.css", "text/css; charset=utf-8")}
COMMANDS = ("start", "stop", "discard", "redo", "quit")


def _response(status: int, body: bytes, content_type: str = "text/plain; charset=utf-8") -> Response:
    reason = {200: "OK", 403: "Forbidden", 404: "Not Found", 503: "Service Unavailable"}[status]
    headers = Headers([("Content-Type", content_type), ("Content-Length", str(len(body))),
                       ("Cache-Control", "no-store"), ("X-Content-Type-Options", "nosniff")])
    return Response(status, reason, headers, body)


def parse_message(text: str, board_size_m):
    """A page message -> a core event, or None if it is not one (bad JSON, unknown type, NaN).

    ``{"type": "pointer", "kind": "down"|"move"|"up", "u": m, "v": m, "t_ms": epoch ms}`` (u, v
    null off the board; t_ms the event's own time stamp, which times the replayed path) or
    ``{"type": "command", "name": "start"|"stop"|"discard"|"redo"|"quit"}``.
    """
    try:
        msg = json.loads(text)
    except (TypeError, ValueError):
        return None
    if not isinstance(msg, dict):
        return None
    if msg.get("type") == "command" and msg.get("name") in COMMANDS:
        return core.Command(msg["name"])
    if msg.get("type") == "pointer" and msg.get("kind") in ("down", "move", "up"):
        u, v = msg.get("u"), msg.get("v")
        point = None
        if all(_finite_number(x) for x in (u, v)):
            half_w, half_h = board_size_m[0] / 2, board_size_m[1] / 2
            if abs(u) <= half_w and abs(v) <= half_h:
                point = (float(u), float(v))
        t_ms = msg.get("t_ms")
        t_s = float(t_ms) / 1e3 if _finite_number(t_ms) else None
        return core.PointerEvent(msg["kind"], point, t_s=t_s)
    return None


def _finite_number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


class WebPad:
    """Front end: the drawing pad server (start with `start`, stop with `close`).

    Parameters
    ----------
    board_size_m : array (2,)
        The board the page draws, m.
    host : str
        Interface to bind (default loopback only).
    port : int
        0 picks a free port.
    camera : ViewProcess, optional
        Source of JPEG frames of the arm (``camera.frame``).
    """

    pointer_source = "browser"  # the source named in meta.json for episodes drawn here

    def __init__(self, board_size_m, host: str = "127.0.0.1", port: int = 0, camera=None):
        self.board_size_m = [float(x) for x in board_size_m]
        self.token = secrets.token_urlsafe(24)
        self.camera = camera
        self.events = queue.Queue()
        self.inputs = []  # (epoch_s received, page's epoch_s or None, event), for latency measurements
        self.view, self.lock = None, threading.Lock()
        self.clients, self.last_client_s = 0, time.monotonic()
        try:
            self.server = serve(self._session, host, port, process_request=self._http, compression=None)
        except OSError as e:
            raise UserError(f"--host {host} --port {port}: cannot listen ({e.strerror or e})")
        self.host, self.port = host, self.server.socket.getsockname()[1]
        self.origin = f"http://{host}:{self.port}"
        self.thread = threading.Thread(target=self.server.serve_forever, name="robot_app-webpad", daemon=True)

    @property
    def url(self) -> str:
        return f"{self.origin}/?token={self.token}"

    def start(self) -> None:
        self.thread.start()

    # ----- HTTP ------------------------------------------------------------------------------
    def _authorised(self, path: str) -> bool:
        given = parse_qs(urlsplit(path).query).get("token", [""])[0]
        return hmac.compare_digest(given.encode(), self.token.encode())

    def _http(self, connection, request):
        if not self._authorised(request.path):
            return _response(403, b"forbidden: this page needs the session's token (see the terminal)\n")
        route = urlsplit(request.path).path
        if request.headers.get("Upgrade", "").lower() == "websocket":
            if route != "/ws" or request.headers.get("Origin") != self.origin:
                return _response(403, b"forbidden: WebSocket from another origin\n")
            return None  # go on with the handshake
        if route == "/view.jpg":
            frame = self.camera.frame if self.camera is not None else None
            return _response(200, frame, "image/jpeg") if frame else _response(503, b"no frame yet\n")
        if route in STATIC:
            name, kind = STATIC[route]
            body = resources.files("robot_app.teleop").joinpath("static", name).read_text()
            if name.endswith(".html"):  # its own links carry the token too
                body = string.Template(body).substitute(token=self.token)
            return _response(200, body.encode(), kind)
        return _response(404, b"not found\n")

    # ----- WebSocket ---------------------------------------------------------------------------
    def _session(self, ws) -> None:
        with self.lock:
            self.clients += 1
        sent_ink, sent_frame, period = (None, 0, None), None, 1.0 / SEND_HZ
        try:
            ws.send(json.dumps({"type": "hello", "board_size_m": self.board_size_m}))
            next_send = time.monotonic()
            while True:
                try:
                    text = ws.recv(timeout=max(0.0, next_send - time.monotonic()))
                    self._receive(text)
                except TimeoutError:
                    pass
                if time.monotonic() >= next_send:
                    next_send += period
                    sent_ink = self._send_state(ws, sent_ink)
                    frame = self.camera.frame if self.camera is not None else None
                    if frame is not None and frame is not sent_frame:
                        ws.send(frame)
                        sent_frame = frame
        except ConnectionClosed:
            pass
        finally:
            with self.lock:
                self.clients -= 1
                self.last_client_s = time.monotonic()

    def _receive(self, text) -> None:
        event = parse_message(text, self.board_size_m)
        if event is None:
            return
        now = time.time()
        try:
            page_s = float(json.loads(text).get("t_ms")) / 1e3
        except (TypeError, ValueError):
            page_s = None
        self.inputs.append((now, page_s, event))
        self.events.put(event)

    def _send_state(self, ws, sent_ink):
        with self.lock:
            view = self.view
        if view is None or view is sent_ink[2]:
            return sent_ink
        episode, n, _ = sent_ink
        if episode != view.episode_id:
            n = 0
        msg = {"type": "state", "t_s": view.t_s, "pen": view.pen_board_m.tolist(), "hand": view.hand_board_m.tolist(),
               "recording": view.recording, "episode_s": view.episode_s, "episode_id": view.episode_id,
               "ink_from": n, "ink": view.ink_board_m[n:].tolist(), "saved": view.saved, "status": view.status}
        ws.send(json.dumps(msg))
        return view.episode_id, len(view.ink_board_m), view

    # ----- front-end protocol ----------------------------------------------------------------
    def poll(self) -> list:
        out = []
        while True:
            try:
                out.append(self.events.get_nowait())
            except queue.Empty:
                break
        if self.camera is not None:
            self.camera.poll()  # collects its frames
        return out + self._tab_gone()

    def _tab_gone(self) -> list:
        with self.lock:
            view, clients, since = self.view, self.clients, time.monotonic() - self.last_client_s
        if view is not None and view.recording and clients == 0 and since > TAB_GONE_S:
            with self.lock:
                self.last_client_s = time.monotonic()
            return [core.Command("partial")]
        return []

    def show(self, view) -> None:
        with self.lock:
            self.view = view
        if self.camera is not None:
            self.camera.show(view)

    def close(self) -> None:
        self.server.shutdown()
        self.thread.join(timeout=2.0)
        if self.camera is not None:
            self.camera.close()
