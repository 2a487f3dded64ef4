"""``live --serve``: the capture's page in a real browser (Debian's chromium, headless, driven
by playwright) while a folder is filled with rendered frames: it shows the instruction, one
sigma bar per axis at the state's ratios, the accepted poses and mirror normals, with no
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
from test_live import SMALL, _feed, _start_on_folder, _wait_for_poses, capture_frames


def _stable_state(url, frames):
    """/state once every frame is in and two reads a second apart agree."""
    direct = urllib.request.build_opener(urllib.request.ProxyHandler({}))
    last = None
    for _ in range(120):
        state = json.loads(direct.open(url + "state", timeout=10).read())
        state.pop("fps")
        if state["frames"] == frames and state["sigma"] and state == last:
            return state
        last = state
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
    frames = capture_frames(5)
    _feed(folder, frames)
    _wait_for_poses(proc, 4)
    state = _stable_state(url, len(frames))
    errors = []
    with sync_playwright() as p:
        context = launch(p, tmp_path / "profile", 1200, 800)
        page = context.new_page()
        page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.on("request", lambda r: None if r.url.startswith((url, "data:"))
                else errors.append(f"request for {r.url}"))
        page.goto(url)
        page.wait_for_function("document.querySelectorAll('#bars .bar').length === 6"
                               " && document.getElementById('frame').naturalWidth > 0",
                               timeout=60_000)
        assert page.inner_text("#instruction") == state["instruction"]
        assert state["instruction"].startswith("next: ")
        ratios = [float(b.get_attribute("data-ratio")) for b in page.query_selector_all(
            "#bars .bar")]
        expected = [s / (state["target_deg"] if i < 3 else state["target_len"])
                    for i, s in enumerate(state["sigma"])]
        assert ratios == pytest.approx(expected, rel=1e-3)
        assert len(page.query_selector_all("#poses li")) == len(state["poses"]) >= 4
        assert len(page.query_selector_all("#dots .normal")) == len(state["normals"]) >= 4
        assert len(page.query_selector_all("#dots .suggested")) == 1
        assert page.eval_on_selector("#frame", "i => i.naturalWidth") == SMALL.width
        screenshot(page, "live.png")
        context.close()
    assert errors == []
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode in (0, 3), err
