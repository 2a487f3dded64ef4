"""Headless Debian chromium for the browser tests, driven by the playwright package.

The tests skip where chromium or playwright is missing, except where
MIRROR_CALIB_REQUIRE_BROWSER=1 (``.ci/run`` sets it and installs chromium), where they fail:
another project's CI that sets CI=true without chromium skips them. Screenshots go to
``out/screenshots/``.
"""

import os
import shutil
from pathlib import Path

import pytest

SHOTS = Path(__file__).resolve().parents[1] / "out" / "screenshots"
# no background traffic: this machine's closed network refuses it
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
         "--disable-component-update", "--disable-sync", "--no-first-run"]


def require_browser() -> None:
    """Skip (or, where MIRROR_CALIB_REQUIRE_BROWSER=1, fail) the calling test unless chromium
    and playwright are here."""
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        why = "the playwright package is not installed (pip install -e .[test])"
    else:
        why = (None if shutil.which("chromium") or Path("/usr/bin/chromium").exists()
               else "chromium is not installed (apt-get install chromium)")
    if why:
        if os.environ.get("MIRROR_CALIB_REQUIRE_BROWSER") == "1":
            pytest.fail(f"browser test where MIRROR_CALIB_REQUIRE_BROWSER=1: {why}")
        pytest.skip(why)


def launch(playwright, profile: Path, width: int, height: int):
    """A headless chromium context with a fresh profile folder."""
    return playwright.chromium.launch_persistent_context(
        str(profile), executable_path=shutil.which("chromium") or "/usr/bin/chromium",
        headless=True, args=FLAGS, viewport={"width": width, "height": height})


def screenshot(page, name: str) -> Path:
    """Keep a full-page screenshot as a test artefact."""
    SHOTS.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(SHOTS / name), full_page=True)
    print(f"screenshot: {SHOTS / name}")
    return SHOTS / name
