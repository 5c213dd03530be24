"""The labelling page, served by the standard library on 127.0.0.1 only.

Routes: `GET /` the page; `GET /api/session` what it draws (`LabelWorkspace.page_data`);
`GET /api/frame/<i>` frame i as PNG (at most 640 px wide); `POST /api/draft` keeps unsaved edits (so a
closed browser loses nothing); `POST /api/save` checks the extents and writes the labels file atomically
(the previous one kept as `.bak`) and removes the draft; `GET /api/export.csv` the per-frame CSV of the
saved labels. Every refused request answers JSON `{"error": "…"}` with status 400.
"""

from __future__ import annotations

import errno
import io
import json
import threading
from functools import lru_cache
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from typing import Any

import numpy as np

from ..errors import ConfigError, SpinefuseError
from ..log import logger
from .document import Extent, extents_of, frame_csv, labels_document, read_labels, save_labels
from .workspace import LabelWorkspace

FRAME_MAX_WIDTH_PX = 640
MAX_BODY_BYTES = 1 << 20


def _png(image: np.ndarray[Any, Any]) -> bytes:
    from PIL import Image

    a = np.asarray(image)
    if a.dtype != np.uint8:
        top = float(np.nanmax(a)) or 1.0
        a = np.clip(a.astype(np.float64) / top * 255.0, 0, 255).astype(np.uint8)
    picture = Image.fromarray(a.squeeze() if a.ndim == 3 and a.shape[2] == 1 else a)
    if picture.width > FRAME_MAX_WIDTH_PX:
        height = round(picture.height * FRAME_MAX_WIDTH_PX / picture.width)
        picture = picture.resize((FRAME_MAX_WIDTH_PX, height))
    out = io.BytesIO()
    picture.save(out, format="PNG")
    return out.getvalue()


class LabelServer:
    """Serves one `LabelWorkspace`; `serve_forever` until `shutdown` (or Ctrl-C in the CLI)."""

    def __init__(self, workspace: LabelWorkspace, port: int = 8765, annotator: str = "") -> None:
        self.workspace = workspace
        self.annotator = annotator
        self.saves = 0
        self._serving = False
        self._lock = threading.Lock()
        handler = _handler(self)
        try:
            self.httpd = ThreadingHTTPServer(("127.0.0.1", port), handler)
        except OSError as exc:
            if exc.errno == errno.EADDRINUSE:
                raise ConfigError(f"port {port} on 127.0.0.1 is in use; choose another with --port") from exc
            raise ConfigError(f"cannot serve on 127.0.0.1:{port}: {exc.strerror or exc}") from exc
        self.frame_png = lru_cache(maxsize=64)(self._frame_png)

    @property
    def url(self) -> str:
        host, port = self.httpd.server_address[:2]
        return f"http://{host!s}:{port}/"

    def serve_forever(self) -> None:
        self._serving = True
        try:
            self.httpd.serve_forever(poll_interval=0.2)
        finally:
            self._serving = False

    def shutdown(self) -> None:
        """Stop serving and close the socket. `http.server`'s shutdown waits for a serve loop to end, so it
        is asked only while one runs (from another thread): a Ctrl-C that lands just before the loop has
        started would otherwise leave it waiting forever."""
        if self._serving:
            self.httpd.shutdown()
        self.httpd.server_close()

    def _frame_png(self, index: int) -> bytes:
        frames = self.workspace.session.frames
        if frames is None or not 0 <= index < len(frames):
            raise ConfigError(f"no frame {index}")
        return _png(frames[index].image)

    def _extents(self, body: dict[str, Any]) -> list[Extent]:
        try:
            return [Extent(str(e["level"]), float(e["start_mm"]), float(e["end_mm"])) for e in body["levels"]]
        except (KeyError, TypeError, ValueError) as exc:
            raise ConfigError(f"levels must be a list of {{level, start_mm, end_mm}} ({exc})") from exc

    def draft(self, body: dict[str, Any]) -> dict[str, Any]:
        ws = self.workspace
        doc = {"recording_sha256": ws.sha256, "levels": [e.__dict__ for e in self._extents(body)]}
        tmp = ws.draft_file.with_name(f".{ws.draft_file.name}.partial")
        with self._lock:
            tmp.write_text(json.dumps(doc), encoding="utf-8")
            tmp.replace(ws.draft_file)
        return {"draft": str(ws.draft_file)}

    def save(self, body: dict[str, Any]) -> dict[str, Any]:
        ws = self.workspace
        doc = labels_document(
            self._extents(body), ws.sha256, annotator=str(body.get("annotator") or self.annotator)
        )
        with self._lock:
            backup = save_labels(ws.labels_file, doc)
            ws.draft_file.unlink(missing_ok=True)
            self.saves += 1
        logger.info("labels saved to %s (%d levels)", ws.labels_file, len(doc["levels"]))
        return {
            "saved": str(ws.labels_file),
            "backup": str(backup) if backup else None,
            "levels": doc["levels"],
        }

    def export_csv(self) -> str:
        ws = self.workspace
        extents = extents_of(read_labels(ws.labels_file, ws.sha256)) if ws.labels_file.is_file() else []
        return frame_csv(extents, ws.frame_t_ns, ws.frame_positions_mm)


def _page() -> bytes:
    return resources.files("spinefuse.label").joinpath("page.html").read_bytes()


def _handler(server: LabelServer) -> type[BaseHTTPRequestHandler]:
    class Handler(BaseHTTPRequestHandler):
        def log_message(self, format: str, *args: Any) -> None:
            logger.debug("label page: " + format, *args)

        def _send(self, status: int, body: bytes, content_type: str) -> None:
            self.send_response(status)
            self.send_header("Content-Type", content_type)
            self.send_header("Content-Length", str(len(body)))
            self.send_header("Cache-Control", "no-store")
            self.end_headers()
            try:
                self.wfile.write(body)
            except (BrokenPipeError, ConnectionResetError):
                logger.debug("label page: the browser went away before %s was answered", self.path)

        def _json(self, doc: Any, status: int = HTTPStatus.OK) -> None:
            self._send(status, json.dumps(doc).encode(), "application/json")

        def _fail(self, exc: Exception) -> None:
            self._json({"error": str(exc)}, HTTPStatus.BAD_REQUEST)

        def do_GET(self) -> None:
            path = self.path.split("?", 1)[0]
            try:
                if path in ("/", "/index.html"):
                    self._send(HTTPStatus.OK, _page(), "text/html; charset=utf-8")
                elif path == "/api/session":
                    self._json(server.workspace.page_data())
                elif path.startswith("/api/frame/"):
                    self._send(HTTPStatus.OK, server.frame_png(int(path.rsplit("/", 1)[1])), "image/png")
                elif path == "/api/export.csv":
                    self._send(HTTPStatus.OK, server.export_csv().encode(), "text/csv; charset=utf-8")
                else:
                    self._json({"error": f"no such page {path}"}, HTTPStatus.NOT_FOUND)
            except (SpinefuseError, ValueError) as exc:
                self._fail(exc)

        def do_POST(self) -> None:
            try:
                length = int(self.headers.get("Content-Length") or 0)
                if length > MAX_BODY_BYTES:
                    raise ConfigError("request too large")
                body = json.loads(self.rfile.read(length) or b"{}")
                if not isinstance(body, dict):
                    raise ConfigError("the request must be a JSON object")
                if self.path == "/api/save":
                    self._json(server.save(body))
                elif self.path == "/api/draft":
                    self._json(server.draft(body))
                else:
                    self._json({"error": f"no such action {self.path}"}, HTTPStatus.NOT_FOUND)
            except (SpinefuseError, ValueError) as exc:
                self._fail(exc)

    return Handler
