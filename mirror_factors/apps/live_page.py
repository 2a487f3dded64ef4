"""``live --serve PORT``: the capture's state as a local web page (127.0.0.1 only).

The page is drawn by the report's front end: the template, style and inlined plotly bundle
of :mod:`mirror_factors.apps.page`, the figures of :mod:`mirror_factors.apps.figures` (the
per-axis 1-sigma as bars against the targets, the mirror normals so far with the suggested
one, the latest frame with the board's points). ``/`` the page (self-contained: no script
or style from elsewhere); ``/state`` the state as JSON: the page's text (status,
instruction), lists (accepted poses, verdict reasons and notes) and figure dicts with a
revision each, which the page polls twice a second and redraws in place (``Plotly.react``)
where the revision changed; ``/frame.jpg?n=N`` the frame of that state (grey JPEG, at most
:data:`FRAME_SIDE` px, encoded when asked for). Figures are built in the server's thread
when the state they show has changed (a new solve; a new frame for the frame's figure),
never in the frame loop.
"""

from __future__ import annotations

import math
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any

import cv2
import numpy as np

from mirror_factors.apps import figures
from mirror_factors.apps.page import Page, esc, script_json
from mirror_factors.errors import InputError

FRAME_SIDE = 960  # px: the longer side of the frame sent to the page
POLL_MS = 500
AXES = ("about x", "about y", "about z")
ALONG = ("along x", "along y", "along z")


def sigma_figure(sigma: list[float] | None, target_deg: float, target_len: float,
                 units: str) -> figures.Figure:
    """The per-axis 1-sigma (``sigma``: attitude deg x/y/z, position x/y/z in ``units``;
    None: no estimate yet) as bars against the targets."""
    values = sigma if sigma is not None else [float("nan")] * 6
    title = ("1-sigma per camera axis against the targets (dashed)" if sigma is not None
             else "1-sigma per camera axis: no estimate yet (targets dashed)")
    return figures.bars_figure([("attitude 1-sigma (deg)", AXES, values[:3]),
                                (f"position 1-sigma ({units})", ALONG, values[3:])],
                               title, 300, targets=(target_deg, target_len))


def sigma_shown(r: dict[str, Any]) -> list[float] | None:
    """A solve's per-axis 1-sigma as shown: attitude in deg, position in the points' unit
    (None before any estimate)."""
    if "sigma" not in r:
        return None
    return [math.degrees(v) for v in r["sigma"][:3]] + list(r["sigma"][3:])


def solve_figures(latest: dict[str, Any] | None, o: Any) -> dict[str, figures.Figure]:
    """The bars and the normals of the worker's latest solve (``live.solve``'s dict)."""
    r = latest or {}
    units = o.units or "units"
    sigma = sigma_shown(r)
    normals = np.asarray(r.get("normals") or np.zeros((0, 3)), float).reshape(-1, 3)
    distances = r.get("distances")
    names = r.get("names") or [f"mirror {k + 1}" for k in range(len(normals))]
    suggested = r.get("suggested")
    return {
        "sigma": sigma_figure(sigma, o.target_deg, o.target_len, units),
        "normals": figures.normals_figure(
            normals, None if distances is None else np.asarray(distances, float), names,
            [] if suggested is None else [(np.asarray(suggested, float), "the next pose")],
            units)}


class PageState:
    """What the page shows of a :class:`~mirror_factors.apps.live.Capture`, its figures
    rebuilt only when the capture's latest solve (or latest frame) is another object; safe
    to call from the server's threads."""

    def __init__(self, cap: Any) -> None:
        self.cap = cap
        self.lock = threading.Lock()
        self.latest: Any = object()  # the solve the figures show (identity)
        self.solve_rev = 0
        self.solve_figs: dict[str, figures.Figure] = {}
        self.shown: Any = object()  # the frame the frame's figure shows (identity)
        self.frame_no = 0
        self.frame_fig: figures.Figure = {}
        self.frame: np.ndarray | None = None
        self.jpeg: bytes | None = None

    def _refresh(self) -> None:
        cap, o = self.cap, self.cap.options
        latest, shown, frames = cap.latest, cap.shown, cap.frames
        if latest is not self.latest:
            self.latest, self.solve_rev = latest, self.solve_rev + 1
            self.solve_figs = solve_figures(latest, o)
        if shown is not self.shown or not self.frame_fig:
            self.shown, self.frame_no, self.jpeg = shown, frames, None
            w, h = o.camera.width, o.camera.height
            if shown is None:
                self.frame = None
                self.frame_fig = figures.frame_figure(w, h, None, None,
                                                      "waiting for the first frame")
            else:
                gray, corners = shown
                scale = min(1.0, FRAME_SIDE / max(gray.shape[:2]))
                self.frame = gray if scale == 1.0 else cv2.resize(
                    gray, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
                found = ("no board found" if corners is None
                         else f"{len(corners)} points detected")
                self.frame_fig = figures.frame_figure(
                    w, h, corners, f"frame.jpg?n={frames}", f"frame {frames}: {found}")

    def state(self) -> dict[str, Any]:
        """The JSON state: the page's text, lists, figures and their revisions, and the data
        they are drawn from (``sigma`` in deg and the points' unit, ``normals`` and the
        ``suggested`` one in the camera frame)."""
        from mirror_factors.calibration.guidance import opening

        cap, o = self.cap, self.cap.options
        with self.lock:
            self._refresh()
            figs = {**self.solve_figs, "frame": self.frame_fig}
            revisions = {"sigma": self.solve_rev, "normals": self.solve_rev,
                         "frame": self.frame_no}
            r = self.latest or {}
        poses = [a.name for a in cap.accepted]
        fps = cap.frames / max(time.perf_counter() - cap.started, 1e-9)
        instruction = (("" if r.get("done") else "next: ") + r["instruction"]
                       if "instruction" in r else "next: " + opening(len(poses)))
        verdict = r.get("verdict")
        status = (f"frames {cap.frames} ({fps:.1f} fps), poses accepted {len(poses)}"
                  + (f", verdict {verdict} (of the calibration of {r.get('verdict_poses')} "
                     "poses)" if verdict else ""))
        notes = [*(r.get("reasons") or []), *(f"note: {n}" for n in r.get("notes") or [])]
        if r.get("odd"):
            notes.append("poses set aside or with outliers (kept): " + ", ".join(r["odd"]))
        if "error" in r:
            notes.append(f"no estimate yet: {r['error']}")
        sigma = sigma_shown(r)
        return {"frames": cap.frames, "fps": fps, "poses": poses, "units": o.units or "units",
                "target_deg": o.target_deg, "target_len": o.target_len,
                "instruction": instruction, "verdict": verdict, "sigma": sigma,
                "normals": r.get("normals") or [], "suggested": r.get("suggested"),
                "text": {"status": status, "instruction": instruction},
                "lists": {"poses": poses, "notes": notes},
                "figures": figs, "revisions": revisions}

    def frame_jpeg(self) -> bytes | None:
        """The frame of the last state, as JPEG (encoded once); None before the first."""
        with self.lock:
            if self.frame is None:
                return None
            if self.jpeg is None:
                ok, data = cv2.imencode(".jpg", self.frame, [cv2.IMWRITE_JPEG_QUALITY, 80])
                self.jpeg = bytes(data) if ok else None
            return self.jpeg

    def page(self) -> str:
        """The page's HTML, its figures drawn from the current state at load."""
        state = self.state()
        page = Page("mirror-calib live")
        page.add("<h1>mirror-calib live</h1>")
        page.add(f'<p class="meta" id="status">{esc(state["text"]["status"])}</p>')
        page.add('<p class="instruction" id="instruction">'
                 f'{esc(state["text"]["instruction"])}</p>')
        frame = page.figure("frame", state["figures"]["frame"], wrap=False)
        bars = page.figure("sigma", state["figures"]["sigma"], wrap=False)
        normals = page.figure("normals", state["figures"]["normals"], wrap=False)
        page.add(f'<div class="row"><div>{frame}</div><div>{bars}'
                 '<h3>accepted poses</h3><ol class="items" id="poses"></ol></div></div>')
        page.add(f'<div class="row"><div>{normals}</div><div><h3>verdict reasons and notes'
                 '</h3><ul class="note" id="notes"></ul></div></div>')
        return page.render(live={"url": "state", "period": POLL_MS, "status": "status",
                                 "ended": "the capture has ended", "lists": state["lists"]})


class LiveServer:
    """The page's HTTP server on 127.0.0.1 in a daemon thread (port 0: any free port)."""

    def __init__(self, cap: Any, port: int) -> None:
        shown = PageState(cap)

        class Handler(BaseHTTPRequestHandler):
            def do_GET(self) -> None:  # noqa: N802 (http.server's name)
                path = self.path.split("?")[0]
                if path == "/":
                    self.send(shown.page().encode(), "text/html; charset=utf-8")
                elif path == "/state":
                    self.send(script_json(shown.state()).encode(), "application/json")
                elif path == "/frame.jpg" and (jpeg := shown.frame_jpeg()) is not None:
                    self.send(jpeg, "image/jpeg")
                elif path == "/favicon.ico":  # none: said so, not as an error
                    self.send(b"", "image/x-icon")
                else:
                    self.send_error(404)

            def send(self, body: bytes, kind: str) -> None:
                self.send_response(200)
                self.send_header("Content-Type", kind)
                self.send_header("Content-Length", str(len(body)))
                self.send_header("Cache-Control", "no-store")
                self.end_headers()
                self.wfile.write(body)

            def log_message(self, *args: Any) -> None:  # the terminal is the status's
                pass

        try:
            self.httpd = ThreadingHTTPServer(("127.0.0.1", port), Handler)
        except OSError as e:
            raise InputError(f"--serve {port}: cannot listen on 127.0.0.1:{port} "
                             f"({e.strerror})") from None
        self.httpd.daemon_threads = True
        self.port = self.httpd.server_address[1]
        self.thread = threading.Thread(target=self.httpd.serve_forever, daemon=True)
        self.thread.start()

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}/"

    def close(self) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()
