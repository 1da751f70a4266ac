"""The browser drawing pad: a local HTTP + WebSocket server and its page (``static/``).

`WebPad` is a teleop front end. It serves the page and a WebSocket on one port (bound to
127.0.0.1 unless asked otherwise; ``--host 0.0.0.0`` for a tablet on the LAN, then one URL per
address is printed). Every request must carry the session's random token (``?token=...``)
or gets a 403 page saying what to do, and a WebSocket upgrade is accepted only from the page's
own origin (`access.origin_matches_host`). The page sends pointer events in board coordinates,
each with its own time stamp, and commands (buttons and keyboard shortcuts); the server
pushes the measured pen, the ink of the episode in progress, the recording state and the last
take's numbers at the display rate, and JPEG frames of the arm from the camera view.

One page controls the session; any other one only watches (its input is ignored; it shows a
notice and a "Take control" button, which sends the token and takes over).

Hostile or broken clients cannot hurt the recording: a message longer than
`MAX_MESSAGE_BYTES` closes its connection, one nested deeper than `MAX_NESTING` or not
understood is ignored, messages beyond `MAX_MESSAGES_PER_S` and commands beyond
`MAX_COMMANDS_PER_S` per page are dropped (a page flooding at `FLOOD_FACTOR` times the
budget is disconnected, so that it cannot starve the physics), the input queue holds at most
`MAX_QUEUED_EVENTS`, and the WebSocket library's own reports (broken
handshakes and the like) are counted instead of printed. Each kind of problem is said once,
when first seen, and counted in one summary line when the pad closes.

A tab closed while recording keeps the episode: after `TAB_GONE_S` without a connected page
the episode in progress is saved as a partial.
"""

import collections
import json
import logging
import math
import queue
import secrets
import string
import sys
import threading
import time
from importlib import resources
from urllib.parse import urlsplit

from websockets.datastructures import Headers
from websockets.exceptions import ConnectionClosed
from websockets.http11 import Response
from websockets.sync.server import serve

from robot_app.errors import UserError
from robot_app.teleop import access, core

TAB_GONE_S = 10.0  # an episode in progress with no page connected this long is saved as a partial, s
SEND_HZ = 40.0  # state checks per second per page; a state is sent when the view changed (33 Hz)
STATIC = {"/": ("pad.html", "text/html; charset=utf-8"), "/pad.js": ("pad.js", "text/javascript; charset=utf-8"),
          "/pad.css": ("pad.css", "text/css; charset=utf-8")}
COMMANDS = ("start", "stop", "discard", "redo", "quit")
MAX_MESSAGE_BYTES = 4096  # a longer WebSocket message closes its connection (a pointer message is ~100 B)
MAX_NESTING = 4  # JSON nested deeper than this is not a pad message: ignored before it is parsed
MAX_COMMANDS_PER_S = 20  # commands from one page beyond this rate are dropped (counted)
MAX_MESSAGES_PER_S = 1000  # messages from one page beyond this rate are dropped unread (counted; a pen sends <= 500)
FLOOD_FACTOR = 5  # a page sending this many times the message budget within one second is disconnected
MAX_QUEUED_EVENTS = 20000  # input waiting for the physics loop beyond this is dropped (counted)
MAX_TRACE_INPUTS = 200000  # inputs kept for --trace (the newest)


def _response(status: int, body: bytes, content_type: str = "text/plain; charset=utf-8") -> Response:
    reason = {200: "OK", 403: "Forbidden", 404: "Not Found", 503: "Service Unavailable"}[status]
    headers = Headers([("Content-Type", content_type), ("Content-Length", str(len(body))),
                       ("Cache-Control", "no-store"), ("X-Content-Type-Options", "nosniff")])
    return Response(status, reason, headers, body)

def shared_routes(request, token: str, what: str, camera):
    """What the pad's and the studio's servers answer alike, before their own routes.

    Returns ``(True, response)`` when answered: a 403 without the token or for a WebSocket
    from another origin, the camera's JPEG at ``/view.jpg``, or None to go on with a WebSocket
    handshake; otherwise ``(False, route)`` for the server's own routes.
    """
    if not access.token_ok(request.path, token):
        return True, _response(403, access.forbidden_page(what), "text/html; charset=utf-8")
    route = urlsplit(request.path).path
    if request.headers.get("Upgrade", "").lower() == "websocket":
        if route != "/ws" or not access.origin_matches_host(request.headers.get("Origin"), request.headers.get("Host")):
            return True, _response(403, f"forbidden: a WebSocket from another origin than {what}'s page\n".encode())
        return True, None  # go on with the handshake
    if route == "/view.jpg":
        frame = camera.frame if camera is not None else None
        return True, _response(200, frame, "image/jpeg") if frame else _response(503, b"no frame yet\n")
    return False, route


def _nesting(text: str) -> int:
    """How deep brackets nest in a JSON text (strings skipped), without parsing it."""
    depth = deepest = 0
    in_string = escaped = False
    for ch in text:
        if in_string:
            if escaped:
                escaped = False
            elif ch == "\\":
                escaped = True
            elif ch == '"':
                in_string = False
        elif ch == '"':
            in_string = True
        elif ch in "[{":
            depth += 1
            deepest = max(deepest, depth)
        elif ch in "]}":
            depth -= 1
    return deepest


def decode_message(text):
    """A page message as a dict, or ``(None, why)`` if it is not one (too deep, bad JSON, not an object)."""
    if not isinstance(text, str):
        return None, "not text"
    if _nesting(text) > MAX_NESTING:
        return None, "nested too deep"
    try:
        msg = json.loads(text)
    except ValueError:
        return None, "not JSON"
    if not isinstance(msg, dict):
        return None, "not a JSON object"
    return msg, None


def parse_message(text: str, board_size_m):
    """A page message -> a core event, or None if it is not one (bad JSON, unknown type, NaN, too deep).

    ``{"type": "pointer", "kind": "down"|"move"|"up", "u": m, "v": m, "t_ms": epoch ms}`` (u, v
    null off the board; t_ms the event's own time stamp, which times the replayed path) or
    ``{"type": "command", "name": "start"|"stop"|"discard"|"redo"|"quit"}``.
    """
    msg, _ = decode_message(text)
    return None if msg is None else _event_of(msg, board_size_m)


def _event_of(msg: dict, board_size_m):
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


class Tally:
    """Problems seen by the server, each kind said once when first seen and counted for a summary."""

    def __init__(self, say):
        self.counts, self.say, self.lock = collections.Counter(), say, threading.Lock()

    def add(self, kind: str, n: int = 1) -> None:
        with self.lock:
            first = kind not in self.counts
            self.counts[kind] += n
        if first:
            self.say(f"pad: {kind} (ignored; further ones are counted)")

    def summary(self):
        """One line, or None if nothing happened."""
        with self.lock:
            items = sorted(self.counts.items(), key=lambda kv: -kv[1])
        return "pad: ignored " + ", ".join(f"{n} x {kind}" for kind, n in items) if items else None


class _TallyHandler(logging.Handler):
    """Routes the WebSocket library's log records (tracebacks of broken handshakes...) into a Tally."""

    def __init__(self, tally: Tally):
        super().__init__(logging.WARNING)
        self.tally = tally

    def emit(self, record) -> None:
        self.tally.add(f"broken connection ({record.getMessage().split(':')[0][:60]})")


class _Budget:
    """One page's message and command counts in the current one-second window."""

    def __init__(self):
        self.start, self.messages, self.commands = time.monotonic(), 0, 0

    def _window(self) -> None:
        now = time.monotonic()
        if now - self.start >= 1.0:
            self.start, self.messages, self.commands = now, 0, 0

    def message(self) -> str:
        """``"ok"``, ``"drop"`` (over the budget) or ``"flood"`` (far over it)."""
        self._window()
        self.messages += 1
        if self.messages > FLOOD_FACTOR * MAX_MESSAGES_PER_S:
            return "flood"
        return "ok" if self.messages <= MAX_MESSAGES_PER_S else "drop"

    def command(self) -> bool:
        self._window()
        self.commands += 1
        return self.commands <= MAX_COMMANDS_PER_S


class WebPad:
    """Front end: the drawing pad server (start with `start`, stop with `close`).

    Parameters
    ----------
    board_size_m : array (2,)
        The board the page draws, m.
    host : str
        Interface to bind (default loopback only; ``0.0.0.0``: every interface).
    port : int
        0 picks a free port.
    camera : ViewProcess, optional
        Source of JPEG frames of the arm (``camera.frame``).
    keep_inputs : bool
        Keep every input with its arrival time in `inputs` (for ``--trace``).
    say : callable (str), optional
        Where the server's one-line notices go (default: stderr).
    """

    pointer_source = "browser"  # the source named in meta.json for episodes drawn here

    def __init__(self, board_size_m, host: str = "127.0.0.1", port: int = 0, camera=None, keep_inputs: bool = True,
                 say=None):
        self.board_size_m = [float(x) for x in board_size_m]
        self.token = secrets.token_urlsafe(24)
        self.camera = camera
        self.events = queue.Queue(maxsize=MAX_QUEUED_EVENTS)
        self.keep_inputs = keep_inputs
        self.inputs = collections.deque(maxlen=MAX_TRACE_INPUTS)  # (epoch_s received, page's epoch_s, event)
        self.view, self.lock = None, threading.Lock()
        self.clients, self.last_client_s = 0, time.monotonic()
        self.pages = []  # the open connections, oldest first
        self.controller = None  # the connection whose input counts
        self.tally = Tally(say or (lambda text: print(text, file=sys.stderr, flush=True)))
        logger = logging.getLogger(f"robot_app.webpad.{id(self)}")
        logger.propagate = False
        logger.addHandler(_TallyHandler(self.tally))
        try:
            self.server = serve(self._session, host, port, process_request=self._http, compression=None,
                                max_size=MAX_MESSAGE_BYTES, logger=logger)
        except OSError as e:
            raise UserError(f"--host {host} --port {port}: cannot listen ({e.strerror or e})")
        self.host, self.port = host, self.server.socket.getsockname()[1]
        self.urls = access.page_urls(host, self.port, self.token)
        self.origin = self.url.split("/?")[0]
        self.thread = threading.Thread(target=self.server.serve_forever, name="robot_app-webpad", daemon=True)

    @property
    def url(self) -> str:
        """The first of `urls` (a LAN address when bound to every interface)."""
        return self.urls[0]

    def start(self) -> None:
        self.thread.start()

    # ----- HTTP ------------------------------------------------------------------------------
    def _http(self, connection, request):
        answered, route = shared_routes(request, self.token, "the drawing pad", self.camera)
        if answered:
            return route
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
            self.pages.append(ws)
            if self.controller is None:
                self.controller = ws
        sent_ink, sent_frame, period = (None, 0, None), None, 1.0 / SEND_HZ
        rate = _Budget()
        try:
            ws.send(json.dumps({"type": "hello", "board_size_m": self.board_size_m}))
            next_send = time.monotonic()
            while True:
                try:
                    text = ws.recv(timeout=max(0.0, next_send - time.monotonic()))
                except TimeoutError:
                    text = None
                if text is not None:
                    verdict = rate.message()
                    if verdict == "flood":
                        self.tally.add(f"page sending over {FLOOD_FACTOR * MAX_MESSAGES_PER_S}/s, disconnected")
                        ws.close(1008, "message flood")
                        return
                    if verdict == "ok":
                        self._receive(ws, text, rate)
                    else:
                        self.tally.add(f"message over {MAX_MESSAGES_PER_S}/s from one page")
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
                self.pages.remove(ws)
                self.last_client_s = time.monotonic()
                if self.controller is ws:  # a reloaded page may have connected before this one closed
                    self.controller = self.pages[0] if self.pages else None

    def _receive(self, ws, text, rate: _Budget) -> None:
        msg, why = decode_message(text)
        if msg is None:
            self.tally.add(f"malformed message ({why})")
            return
        if msg.get("type") == "take_control":
            if isinstance(msg.get("token"), str) and access.token_ok(f"/?token={msg['token']}", self.token):
                with self.lock:
                    self.controller = ws
            else:
                self.tally.add("take-control without the token")
            return
        event = _event_of(msg, self.board_size_m)
        if event is None:
            self.tally.add("unknown message")
            return
        with self.lock:
            in_control = self.controller is ws
        if not in_control:
            return  # a page that watches: its input does nothing (it says so)
        if isinstance(event, core.Command) and not rate.command():
            self.tally.add(f"command over {MAX_COMMANDS_PER_S}/s")
            return
        try:
            self.events.put_nowait(event)
        except queue.Full:
            self.tally.add("input beyond the queue's bound")
            return
        if self.keep_inputs:
            self.inputs.append((time.time(), event.t_s if isinstance(event, core.PointerEvent) else None, event))

    def _send_state(self, ws, sent_ink):
        with self.lock:
            view, control, pages = self.view, self.controller is ws, self.clients
        if view is None or (view is sent_ink[2] and sent_ink[3:] == (control, pages)):
            return sent_ink
        episode, n = sent_ink[:2]
        if episode != view.episode_id:
            n = 0
        msg = {"type": "state", "t_s": view.t_s, "pen": view.pen_board_m.tolist(), "hand": view.hand_board_m.tolist(),
               "recording": view.recording, "episode_s": view.episode_s, "episode_id": view.episode_id,
               "ink_from": n, "ink": view.ink_board_m[n:].tolist(), "saved": view.saved, "status": view.status,
               "take": view.take, "control": control, "pages": pages}
        ws.send(json.dumps(msg))
        return view.episode_id, len(view.ink_board_m), view, control, pages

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
        line = self.tally.summary()
        if line is not None:
            self.tally.say(line)
