"""``live --serve PORT``: the capture's state as a local web page (127.0.0.1 only).

``/`` the page (self-contained: no script or style from elsewhere); ``/state`` the state as
JSON (frames, poses, the per-axis 1-sigma against the targets, the verdict, the
instruction, the mirror normals so far and the suggested one, as the mirror's top and side
angles of :mod:`~mirror_factors.calibration.guidance`); ``/frame.jpg`` the latest frame
with the board's corners drawn (encoded when asked for, not per frame). The page polls
both twice a second.
"""

from __future__ import annotations

import json
import math
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any

import cv2
import numpy as np

from mirror_factors.errors import InputError

PAGE = """<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>mirror-calib live</title>
<link rel="icon" href="data:,">
<style>
body { font: 15px sans-serif; margin: 12px; color: #222; }
#wrap { display: flex; gap: 18px; flex-wrap: wrap; }
#frame { max-width: 640px; width: 100%; border: 1px solid #999; }
#instruction { font-size: 20px; font-weight: bold; margin: 8px 0; min-height: 1.3em; }
.bar { display: flex; align-items: center; gap: 6px; margin: 3px 0; }
.bar .label { width: 150px; } .bar .track { position: relative; width: 260px; height: 14px;
  background: #eee; } .bar .fill { height: 100%; }
.bar .target { position: absolute; left: 33.3%; top: -3px; bottom: -3px; width: 2px;
  background: #222; }
.ok { background: #3a3; } .far { background: #d63; }
#poses { max-height: 200px; overflow-y: auto; font-size: 13px; }
</style></head><body>
<div id="status">waiting for the capture...</div>
<div id="instruction"></div>
<div id="wrap">
 <div><img id="frame" alt="latest frame"></div>
 <div>
  <h3>1-sigma against the targets (the line)</h3><div id="bars"></div>
  <h3>mirror normals: side (x) and top (y) angles, deg</h3>
  <svg id="normals" width="220" height="220" viewBox="-55 -55 110 110">
   <rect x="-50" y="-50" width="100" height="100" fill="none" stroke="#999"
    stroke-width="0.5"></rect>
   <line x1="-50" y1="0" x2="50" y2="0" stroke="#ccc" stroke-width="0.4"></line>
   <line x1="0" y1="-50" x2="0" y2="50" stroke="#ccc" stroke-width="0.4"></line>
   <g id="dots"></g></svg>
  <h3>accepted poses</h3><ol id="poses"></ol>
 </div>
</div>
<script>
"use strict";
const AXES = ["attitude x", "attitude y", "attitude z", "position x", "position y",
              "position z"];
function bars(state) {
  const box = document.getElementById("bars");
  box.textContent = "";
  if (!state.sigma) return;
  state.sigma.forEach((s, i) => {
    const target = i < 3 ? state.target_deg : state.target_len;
    const ratio = s / target;
    const row = document.createElement("div");
    row.className = "bar";
    row.dataset.ratio = ratio.toFixed(4);
    const label = document.createElement("span");
    label.className = "label";
    label.textContent = AXES[i] + " " + s.toPrecision(3) + (i < 3 ? " deg" : " " + state.units);
    const track = document.createElement("span");
    track.className = "track";
    const fill = document.createElement("span");
    fill.className = "fill " + (ratio <= 1 ? "ok" : "far");
    fill.style.display = "block";
    fill.style.width = Math.min(100, 100 * ratio / 3) + "%";
    const mark = document.createElement("span");
    mark.className = "target";
    track.append(fill, mark);
    row.append(label, track);
    box.append(row);
  });
}
function dots(state) {
  const g = document.getElementById("dots");
  g.textContent = "";
  const ns = "http://www.w3.org/2000/svg";
  const add = (p, cls, r, fill, stroke) => {
    const c = document.createElementNS(ns, "circle");
    c.setAttribute("cx", p[1]); c.setAttribute("cy", -p[0]); c.setAttribute("r", r);
    c.setAttribute("fill", fill); c.setAttribute("stroke", stroke);
    c.setAttribute("class", cls); g.append(c);
  };
  (state.normals || []).forEach(p => add(p, "normal", 1.8, "#36c", "none"));
  if (state.suggested) add(state.suggested, "suggested", 4, "none", "#d63");
}
async function poll() {
  try {
    const state = await (await fetch("/state", {cache: "no-store"})).json();
    document.getElementById("status").textContent =
      "frames " + state.frames + " (" + state.fps.toFixed(1) + " fps), poses accepted " +
      state.poses.length + (state.verdict ? ", verdict " + state.verdict : "");
    document.getElementById("instruction").textContent = state.instruction;
    bars(state);
    dots(state);
    const list = document.getElementById("poses");
    list.textContent = "";
    state.poses.forEach(n => { const li = document.createElement("li");
                               li.textContent = n; list.append(li); });
    const img = new Image();
    img.onload = () => { document.getElementById("frame").src = img.src; };
    img.src = "/frame.jpg?n=" + state.frames;
  } catch (e) {
    document.getElementById("status").textContent = "the capture has ended";
    return;
  }
  setTimeout(poll, 500);
}
poll();
</script></body></html>
"""


def page_state(cap: Any) -> dict[str, Any]:
    """The page's data from a :class:`~mirror_factors.apps.live.Capture`."""
    import time

    from mirror_factors.calibration.guidance import mirror_angles, opening

    o = cap.options
    r = cap.latest or {}
    state: dict[str, Any] = {
        "frames": cap.frames,
        "fps": cap.frames / max(time.perf_counter() - cap.started, 1e-9),
        "poses": [a.name for a in cap.accepted], "units": o.units or "units",
        "target_deg": o.target_deg, "target_len": o.target_len,
        "instruction": (("" if r.get("done") else "next: ") + r["instruction"]
                        if "instruction" in r else "next: " + opening(len(cap.accepted))),
        "verdict": r.get("verdict"), "sigma": None, "normals": [], "suggested": None}
    if "sigma" in r:
        s = r["sigma"]
        state["sigma"] = [math.degrees(v) for v in s[:3]] + list(s[3:])

        def angles(n: list[float]) -> list[float]:
            top, side = mirror_angles(np.asarray(n))
            return [math.degrees(float(top)), math.degrees(float(side))]

        state["normals"] = [angles(n) for n in r["normals"]]
        state["suggested"] = None if r["suggested"] is None else angles(r["suggested"])
    return state


def frame_jpeg(cap: Any) -> bytes | None:
    """The latest frame with its quick corners drawn, as JPEG; None before the first."""
    shown = cap.shown
    if shown is None:
        return None
    gray, corners = shown
    img = cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR)
    if corners is not None:
        r = max(2, gray.shape[1] // 300)
        for u, v in corners:
            cv2.circle(img, (int(round(u)), int(round(v))), r, (0, 200, 0), -1)
    ok, data = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 80])
    return bytes(data) if ok else None


class LiveServer:
    """The page's HTTP server on 127.0.0.1 in a daemon thread (port 0: any free port)."""

    def __init__(self, cap: Any, port: int) -> None:
        class Handler(BaseHTTPRequestHandler):
            def do_GET(self) -> None:  # noqa: N802 (http.server's name)
                path = self.path.split("?")[0]
                if path == "/":
                    self.send(PAGE.encode(), "text/html; charset=utf-8")
                elif path == "/state":
                    self.send(json.dumps(page_state(cap)).encode(), "application/json")
                elif path == "/frame.jpg" and (jpeg := frame_jpeg(cap)) is not None:
                    self.send(jpeg, "image/jpeg")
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
