"""``report.html`` in a real browser (Debian's chromium, headless, driven by playwright):
it renders with no console error, shows the verdict and the pose, sorts its table, and a
click on an image row shows that image's overlay. Screenshots go to ``out/screenshots/``.

Skips where chromium or playwright is missing, except where MIRROR_CALIB_REQUIRE_BROWSER=1
(.ci/run sets it), where it fails.
"""

import json
from pathlib import Path

import numpy as np
import pytest
from browser import launch, require_browser, screenshot

from mirror_factors.apps.cli import main
from mirror_factors.apps.datasets import takahashi2012, takahashi2012_dir
from mirror_factors.core.simulation import STRONG_DISTORTION_CAMERA, simulate

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def browser(tmp_path_factory):
    require_browser()
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        context = launch(p, tmp_path_factory.mktemp("chromium-profile"), 1300, 900)
        yield context
        context.close()


def open_report(context, path: Path):
    """The page at ``path`` once every plot is drawn, and the console errors it logged (and
    any request it made for something other than itself)."""
    page = context.new_page()
    errors = []
    page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
    page.on("pageerror", lambda e: errors.append(str(e)))
    # offline: the page asks for nothing but itself (and its data: images)
    page.on("request", lambda r: None if r.url.startswith(("file:", "data:"))
            else errors.append(f"request for {r.url}"))
    page.goto(path.as_uri())
    page.wait_for_function(
        "document.querySelectorAll('[data-figure]:not(.js-plotly-plot)').length === 0"
        " && document.querySelectorAll('[id^=view-]:not(.js-plotly-plot)').length === 0",
        timeout=60_000)
    return page, errors


def check_row_click(page, view: str, index: int, name: str) -> None:
    page.click(f'table[data-view="{view}"] tr[data-item="{index}"]')
    page.wait_for_selector(f'#view-{view}[data-shown="{index}"]')
    assert name in page.locator(f"#view-{view} .gtitle").text_content()
    assert page.locator(f'table[data-view="{view}"] tr.selected').get_attribute(
        "data-item") == str(index)
    # the observed points and the residual vectors are drawn
    assert page.locator(f"#view-{view} .scatterlayer .trace").count() >= 2


def test_real_set_report_in_a_browser(browser, tmp_path):
    data = takahashi2012()
    for img in data["images"]:  # the bundled photographs, so that the overlays show them
        img["path"] = str(takahashi2012_dir() / f"{img['name']}.jpg")
    obs, res = tmp_path / "obs.json", tmp_path / "res.json"
    obs.write_text(json.dumps(data))
    assert main(["calibrate", str(obs), "-o", str(res)]) in (0, 3)
    result = json.loads(res.read_text())
    assert main(["report", str(res), str(obs), "-o", str(tmp_path / "rep"), "--max-images",
                 "0"]) == 0
    page, errors = open_report(browser, tmp_path / "rep" / "report.html")
    assert not errors, errors
    assert page.inner_text("[data-verdict]") == result["quality"].upper()
    text = page.inner_text("main")
    t = result["cam_from_base"]["translation"]
    assert " ".join(f"{v:.9g}" for v in t) in text
    assert result["transforms"]["urdf_origin"] in text
    # sorted by RMS (twice: descending), the worst image comes first
    header = page.locator('table[data-view="c0-images"] th', has_text="RMS px")
    header.click()
    header.click()
    cells = 'table[data-view="c0-images"] tbody tr td:nth-child(6)'
    rms = [float(v) for v in page.locator(cells).all_inner_texts()]
    assert len(rms) == 5 and rms == sorted(rms, reverse=True) and rms[0] > rms[-1]
    check_row_click(page, "c0-images", 1, "input2")
    href = page.locator("#view-c0-images image").first.get_attribute("href")
    assert href.startswith("data:image/jpeg;base64,")  # the photograph, from the page itself
    button = page.locator(".code button").first
    button.click()
    page.wait_for_function("document.querySelector('.code button').textContent === 'copied'")
    screenshot(page, "report_takahashi2012.png")
    assert not errors, errors


def test_rig_report_in_a_browser(browser, tmp_path):
    rng = np.random.default_rng(3)
    files = []
    for k, camera in enumerate([None, STRONG_DISTORTION_CAMERA]):
        scene = simulate(rng, n_images=20, **({"camera": camera} if camera else {}))
        files.append(tmp_path / f"cam{k}.json")
        files[-1].write_text(json.dumps(scene.observation_set().to_dict()))
    res = tmp_path / "rig.json"
    assert main(["calibrate", *map(str, files), "-o", str(res)]) in (0, 3)
    result = json.loads(res.read_text())
    assert main(["report", str(res), *map(str, files), "-o", str(tmp_path / "rep"),
                 "--max-images", "0"]) == 0
    page, errors = open_report(browser, tmp_path / "rep" / "report.html")
    assert not errors, errors
    assert page.locator("[data-verdict]").first.inner_text() == result["quality"].upper()
    text = page.inner_text("main")
    assert "cam1_from_cam0" in text
    for cam in result["cameras"]:
        t = cam["cam_from_base"]["translation"]
        assert " ".join(f"{v:.9g}" for v in t) in text
    check_row_click(page, "c1-images", 3, "sim_0003")
    screenshot(page, "report_rig.png")
    assert not errors, errors
