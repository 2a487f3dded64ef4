"""``live --serve``: the capture's page in a real browser (Debian's chromium, headless, driven
by playwright) while a folder is filled with rendered frames: drawn by the report's front
end (plotly figures updated in place from the state), it shows the instruction, one sigma
bar per axis at the state's values against the targets, the accepted poses, the mirror
normals so far and the suggested one, the latest frame behind its detected points, with no
console error. The screenshot goes to ``out/screenshots/live.png``.

Skips where chromium or playwright is missing, except where MIRROR_CALIB_REQUIRE_BROWSER=1
(.ci/run sets it), where it fails.
"""

import json
import signal
import time
import urllib.request

import pytest
from browser import launch, require_browser, screenshot
from test_live import COLS, ROWS, SMALL, _feed, _start_on_folder, _wait_for_poses, capture_frames


def _stable_state(url, frames):
    """/state once every frame is in and two reads a second apart agree."""
    direct = urllib.request.build_opener(urllib.request.ProxyHandler({}))
    last = None
    for _ in range(120):
        state = json.loads(direct.open(url + "state", timeout=10).read())
        same = {k: v for k, v in state.items() if k not in ("fps", "text")}  # fps: the clock's
        if state["frames"] == frames and state["sigma"] and same == last:
            return state
        last = same
        time.sleep(1.0)
    raise AssertionError(f"the state did not settle: {last}")


def test_the_page_shows_the_capture_in_a_browser(tmp_path):
    require_browser()
    from playwright.sync_api import sync_playwright

    (tmp_path / "cam.json").write_text(json.dumps(SMALL.to_dict()))
    folder, out = tmp_path / "incoming", tmp_path / "out"
    folder.mkdir()
    proc = _start_on_folder(tmp_path, folder, out, "--serve", "0")
    first = proc.stdout.readline()
    assert first.startswith("the capture's page: http://127.0.0.1:"), first
    url = first.split(": ", 1)[1].strip()
    frames = capture_frames(5)[:-3]  # ends on a held pose: the board in the last frame
    _feed(folder, frames)
    _wait_for_poses(proc, 4)
    state = _stable_state(url, len(frames))
    errors = []
    with sync_playwright() as p:
        context = launch(p, tmp_path / "profile", 1200, 800)
        page = context.new_page()
        page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.on("request", lambda r: None if r.url.startswith((url, "data:", "blob:"))
                else errors.append(f"request for {r.url}"))
        page.goto(url)
        # drawn by the report's front end: plotly figures, redrawn in place from /state
        page.wait_for_function(
            "['fig-sigma', 'fig-normals', 'fig-frame'].every(id =>"
            " document.getElementById(id).classList.contains('js-plotly-plot'))"
            " && document.querySelectorAll('#fig-frame .imagelayer image').length === 1"
            " && document.querySelector('#fig-frame .imagelayer image')"
            ".getAttribute('href').startsWith('blob:')"
            f" && document.getElementById('fig-frame').dataset.revision === '{len(frames)}'",
            timeout=60_000)
        assert page.inner_text("#instruction") == state["instruction"]
        assert state["instruction"].startswith("next: ")
        assert page.inner_text("#status").startswith(f"frames {len(frames)} (")
        # six bars drawn, at the state's sigmas, the targets as dashed lines
        assert page.locator("#fig-sigma .bars .point path").count() == 6
        drawn = page.evaluate("() => document.getElementById('fig-sigma').data"
                              ".flatMap(t => t.y)")
        assert drawn == pytest.approx(state["sigma"], rel=1e-4, abs=1e-6)
        lines = page.evaluate("() => document.getElementById('fig-sigma').layout.shapes"
                              ".map(s => s.y0)")
        assert lines == [state["target_deg"], state["target_len"]]
        assert page.locator("#fig-sigma .shapelayer path").count() == 2
        assert len(page.query_selector_all("#poses li")) == len(state["poses"]) >= 4
        # the normals so far and the suggested one: a point each on the polar plot
        assert page.locator("#fig-normals .scatterlayer .trace").count() == 2
        assert page.locator("#fig-normals .scatterlayer .trace").nth(0).locator(
            ".point").count() == len(state["normals"]) >= 4
        assert page.locator("#fig-normals .scatterlayer .trace").nth(1).locator(
            ".point").count() == 1 and state["suggested"] is not None
        # the latest frame behind its detected points, in the camera's pixels
        assert page.evaluate("() => document.getElementById('fig-frame').layout"
                             ".images[0].sizex") == SMALL.width
        size = page.evaluate("""() => new Promise(done => { const i = new Image();
            i.onload = () => done([i.naturalWidth, i.naturalHeight]);
            i.src = document.querySelector('#fig-frame .imagelayer image')
              .getAttribute('href'); })""")
        assert size == [SMALL.width, SMALL.height]
        assert page.locator("#fig-frame .scatterlayer .point").count() == COLS * ROWS
        assert f"{COLS * ROWS} points detected" in page.text_content("#fig-frame .gtitle")
        screenshot(page, "live.png")
        context.close()
    assert errors == []
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode in (0, 3), err
