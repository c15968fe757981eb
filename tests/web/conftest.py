"""Fixtures for the browser tests: a built web client, a running console server on
127.0.0.1 and Debian's Chromium driven headless by Playwright."""

from __future__ import annotations

import os
import shutil
import subprocess
from collections.abc import Iterator
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
WEB = ROOT / "web"
DIST = WEB / "dist"
ARTIFACTS = ROOT / "test-artifacts" / "web"
CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--no-first-run",
    "--disable-quic",
    "--disable-sync",
]


def _sources_newer_than_dist() -> bool:
    stamp = DIST / "index.html"
    if not stamp.exists():
        return True
    built = stamp.stat().st_mtime
    sources = [*WEB.glob("*.html"), *WEB.glob("src/**/*")]
    return any(p.is_file() and p.stat().st_mtime > built for p in sources)


@pytest.fixture(scope="session")
def web_dist() -> Path:
    """web/dist, built first when missing or older than the sources."""
    _require_chromium()  # only the browser tests use the build
    if _sources_newer_than_dist():
        npm = shutil.which("npm")
        if npm is None:
            pytest.fail("web/dist is missing or stale and npm is not installed; run `make web`")
        if not (WEB / "node_modules").is_dir():
            subprocess.run([npm, "ci", "--no-audit", "--no-fund"], cwd=WEB, check=True)
        subprocess.run([npm, "run", "build"], cwd=WEB, check=True, capture_output=True)
    return DIST


def _require_chromium() -> None:
    if not CHROMIUM.exists():
        pytest.skip(f"{CHROMIUM} is missing: install Debian's chromium package (make setup does)")


@pytest.fixture(scope="package")
def browser() -> Iterator[object]:
    """One headless Chromium for the browser tests. Package scope, not session: Playwright's
    sync API keeps an event loop running in the main thread while it is open, and a test
    outside tests/web that calls ``asyncio.run`` after it (as under pytest-xdist, whose
    workers interleave packages) would fail."""
    _require_chromium()
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS, headless=True)
        try:
            yield b
        finally:
            b.close()


@pytest.fixture(scope="session")
def artifacts() -> Path:
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    return ARTIFACTS


@pytest.fixture()
def page(browser: object, artifacts: Path, request: pytest.FixtureRequest) -> Iterator[object]:
    from playwright.sync_api import Browser

    assert isinstance(browser, Browser)
    ctx = browser.new_context(viewport={"width": 1600, "height": 1000}, device_scale_factor=1)
    pg = ctx.new_page()
    errors: list[str] = []
    pg.on("pageerror", lambda e: errors.append(str(e)))
    try:
        yield pg
        assert errors == [], f"uncaught errors in the page: {errors}"
    finally:
        if os.environ.get("GRASP_E2E_TRACE"):
            pg.screenshot(path=str(artifacts / f"{request.node.name}.png"))
        ctx.close()
