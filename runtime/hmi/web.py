"""The operator's web page and its small HTTP server (standard library only).

``HmiServer(controller, web_buttons, host=..., port=..., token=...)`` serves:

- ``GET /``: the page (:mod:`runtime.hmi.page`);
- ``GET /api/status``: the status snapshot as JSON (``runtime.hmi.feed``: the controller's
  snapshot with the cell's layout and the recent decisions);
- ``POST /api/button`` ``{"button": name}``: an operator button press (operations and
  commands), handed to the controller through :class:`drivers.buttons.WebButtons`;
- ``POST /api/policy`` ``{"policy": name, "model": dir or null, "mode": optional}``: switch
  policy/model at the next task boundary (the model is loaded in the request's thread);
- ``POST /api/retrain``, ``POST /api/rollback`` ``{}``: with a model registry, ask for a
  retraining in the background, or go back to the previous model at the next task boundary
  (runtime/learning/learner.py).

Off the network by default: it binds 127.0.0.1. Bound to any other address it refuses to start
without a token (>= 16 characters); with a token every request must carry it (``X-HRC-Token``
header or ``?token=``), compared in constant time. Without a token the server only answers
requests whose Host header names a loopback address (against DNS rebinding), whatever the
method. POSTs must be ``application/json`` and carry the page's own origin (scheme ``http``,
the Host's host and port; a missing or ``null`` Origin is refused: browsers send it on every
POST), so another site cannot press the cell's buttons from the operator's browser.
"""

from __future__ import annotations

import hmac
import json
import logging
import threading
from collections.abc import Callable
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from urllib.parse import parse_qs, urlsplit

from drivers.buttons.web import WebButtons
from runtime.controller.settings import is_loopback
from runtime.hmi.page import PAGE

log = logging.getLogger("hrc_cell.hmi")

PolicyLoader = Callable[[str, str | None, str | None], str]
MAX_BODY = 4096


class HmiError(RuntimeError):
    pass


class HmiServer:
    def __init__(self, controller, web_buttons: WebButtons, *, host: str = "127.0.0.1",
                 port: int = 8765, token: str = "",
                 policy_loader: PolicyLoader | None = None,
                 snapshot: Callable[[], dict] | None = None,
                 actions: dict[str, Callable[[], str]] | None = None) -> None:
        if not is_loopback(host) and len(token) < 16:
            raise HmiError(f"the web page would be reachable from the network on {host!r}: "
                           "a token of at least 16 characters is required ([hmi] token)")
        self.controller = controller
        self.web_buttons = web_buttons
        self.host, self.token = host, token
        self.policy_loader = policy_loader
        # the status the page shows (runtime.hmi.feed.StatusFeed.snapshot: with the layout)
        self.snapshot = snapshot or controller.snapshot
        self.actions = dict(actions or {})  # "retrain", "rollback": -> a message
        server = ThreadingHTTPServer((host, port), _make_handler(self))
        server.daemon_threads = True
        self._server = server
        self.port = server.server_address[1]
        self._thread: threading.Thread | None = None

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        q = f"/?token={self.token}" if self.token else "/"
        return f"http://{host}:{self.port}{q}"

    def start(self) -> HmiServer:
        self._thread = threading.Thread(target=self._server.serve_forever, name="hmi-web",
                                        daemon=True, kwargs={"poll_interval": 0.2})
        self._thread.start()
        return self

    def close(self) -> None:
        self._server.shutdown()
        self._server.server_close()
        if self._thread is not None:
            self._thread.join(timeout=5)

    def __enter__(self) -> HmiServer:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()


def _make_handler(hmi: HmiServer):
    class Handler(BaseHTTPRequestHandler):
        server_version = "hrc-cell"

        def log_message(self, fmt: str, *args) -> None:
            log.debug("%s " + fmt, self.address_string(), *args)

        # -------------------------------------------------------------- helpers
        def _reply(self, code: int, body: bytes, ctype: str) -> None:
            self.send_response(code)
            self.send_header("Content-Type", ctype)
            self.send_header("Content-Length", str(len(body)))
            self.send_header("Cache-Control", "no-store")
            self.send_header("X-Content-Type-Options", "nosniff")
            self.send_header("X-Frame-Options", "DENY")
            self.end_headers()
            self.wfile.write(body)

        def _json(self, code: int, obj) -> None:
            self._reply(code, json.dumps(obj).encode(), "application/json")

        def _authorised(self) -> bool:
            """Every method: the token when there is one, else a loopback Host header."""
            if hmi.token:
                given = self.headers.get("X-HRC-Token", "")
                if not given:
                    given = parse_qs(urlsplit(self.path).query).get("token", [""])[0]
                if hmac.compare_digest(given.encode(), hmi.token.encode()):
                    return True
                self._json(401, {"error": "token required (open the page with ?token=...)"})
                return False
            host = _host_name(self.headers.get("Host") or "")
            if not is_loopback(host):
                self._json(403, {"error": f"Host {host!r} is not a loopback address"})
                return False
            return True

        def _same_origin(self) -> bool:
            """A POST must say where it comes from (browsers send Origin on every POST) and
            come from the page's own origin: this plain-HTTP server's scheme, the Host it was
            asked for, and the port (a missing port is the scheme's default)."""
            origin = self.headers.get("Origin")
            if origin is None or origin.strip() == "null":
                self._json(403, {"error": "a POST needs the page's Origin header (missing or "
                                 "null: refused)"})
                return False
            if not _same_origin(origin, self.headers.get("Host") or ""):
                self._json(403, {"error": f"cross-origin request refused (Origin {origin!r})"})
                return False
            return True

        def _body(self) -> dict | None:
            ctype = (self.headers.get("Content-Type") or "").split(";")[0].strip()
            if ctype != "application/json":
                self._json(415, {"error": "Content-Type must be application/json"})
                return None
            try:
                n = int(self.headers.get("Content-Length") or 0)
            except ValueError:
                n = -1
            if not 0 <= n <= MAX_BODY:
                self._json(413, {"error": f"body must be 0..{MAX_BODY} bytes"})
                return None
            try:
                data = json.loads(self.rfile.read(n) or b"{}")
            except json.JSONDecodeError as e:
                self._json(400, {"error": f"invalid JSON: {e.msg}"})
                return None
            if not isinstance(data, dict):
                self._json(400, {"error": "expected a JSON object"})
                return None
            return data

        def _refuse_method(self) -> None:
            if self._authorised():  # the Host check (or the token) on every method
                self._json(405, {"error": f"method {self.command} not allowed"})

        do_HEAD = do_PUT = do_DELETE = do_PATCH = do_OPTIONS = _refuse_method  # noqa: N815

        # -------------------------------------------------------------- routes
        def do_GET(self) -> None:  # noqa: N802 (http.server's naming)
            if not self._authorised():
                return
            path = urlsplit(self.path).path
            if path in ("/", "/index.html"):
                self._reply(200, PAGE.encode(), "text/html; charset=utf-8")
            elif path == "/api/status":
                self._json(200, hmi.snapshot())
            else:
                self._json(404, {"error": f"no such page {path!r}"})

        def do_POST(self) -> None:  # noqa: N802
            if not self._authorised() or not self._same_origin():
                return
            path = urlsplit(self.path).path
            data = self._body()
            if data is None:
                return
            if path == "/api/button":
                name = data.get("button")
                if not isinstance(name, str):
                    self._json(400, {"error": "field 'button': expected a string"})
                    return
                try:
                    ev = hmi.web_buttons.press(name)
                except ValueError as e:
                    self._json(400, {"error": str(e)})
                    return
                except Exception as e:
                    self._json(503, {"error": str(e)})
                    return
                self._json(200, {"ok": True, "message": f"pressed {name}",
                                 "t_s": round(ev.t_s, 3)})
            elif path == "/api/policy":
                if hmi.policy_loader is None:
                    self._json(501, {"error": "policy switching is not enabled"})
                    return
                name, model, mode = data.get("policy"), data.get("model"), data.get("mode")
                if not isinstance(name, str) or not (model is None or isinstance(model, str)) \
                        or not (mode is None or isinstance(mode, str)):
                    self._json(400, {"error": "expected {policy: str, model: str|null, "
                                     "mode: str|null}"})
                    return
                try:
                    label = hmi.policy_loader(name, model or None, mode)
                except Exception as e:  # a bad name, a model for another scenario...
                    self._json(400, {"error": f"{type(e).__name__}: {e}"})
                    return
                self._json(200, {"ok": True, "message": f"{label}: from the next task"})
            elif path in ("/api/retrain", "/api/rollback"):
                fn = hmi.actions.get(path.rsplit("/", 1)[1])
                if fn is None:
                    self._json(501, {"error": "no model registry: run the cell with "
                                     "--registry DIR"})
                    return
                try:
                    message = fn()
                except Exception as e:  # nothing to roll back to...
                    self._json(400, {"error": f"{type(e).__name__}: {e}"})
                    return
                self._json(200, {"ok": True, "message": message})
            else:
                self._json(404, {"error": f"no such endpoint {path!r}"})

    return Handler


def _host_name(host_header: str) -> str:
    """The host of a Host header (``127.0.0.1:8765``, ``[::1]:8765``, ``localhost``)."""
    h = host_header.strip()
    if h.startswith("["):
        return h[1:].split("]", 1)[0]
    return h.rsplit(":", 1)[0] if h.count(":") == 1 else h


def _split_origin(value: str, default_scheme: str | None = None) -> tuple[str, str, int] | None:
    """(scheme, host, port) of an origin or a Host header, or None when it is not one."""
    try:
        u = urlsplit(value if default_scheme is None else f"{default_scheme}://{value}")
        port = u.port
    except ValueError:
        return None
    if u.scheme not in ("http", "https") or not u.hostname:
        return None
    if default_scheme is None and (u.path not in ("", "/") or u.query or u.username):
        return None
    return u.scheme, u.hostname.lower(), port or (443 if u.scheme == "https" else 80)


def _same_origin(origin: str, host_header: str) -> bool:
    """``origin`` is this plain-HTTP server's own origin as the browser was asked for it:
    scheme ``http``, the Host header's host and port."""
    o, h = _split_origin(origin.strip()), _split_origin(host_header.strip(), "http")
    return o is not None and h is not None and o == h
