"""Shared set-up of the browser tests: a server with the engine and a protocol of the test's own, Debian's
headless Chromium driven by Playwright that may load nothing but loopback, and sign-in."""

import tempfile
from contextlib import contextmanager
from pathlib import Path

from api_support import PROTOCOLS_DIR, ROLES, TOLERANT, LiveServer
from app.api.context import AppContext
from app.runtime.manager import RunManager

ARTIFACTS = Path(__file__).resolve().parent.parent / "test-artifacts"
CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
                 "--disable-sync", "--no-first-run"]
LOOPBACK = ("http://127.0.0.1", "ws://127.0.0.1", "blob:", "data:")
TIMEOUT_MS = 20_000


@contextmanager
def engine_server(data_dir: Path, protocol_yaml: str, live_view: bool = False):
    """(LiveServer, {role: token}) over data_dir with the engine, the shipped library and protocol_yaml stored."""
    manager = RunManager(data_dir, policy=TOLERANT)
    context = AppContext.open(data_dir, protocols_dir=PROTOCOLS_DIR, run_manager=manager)
    try:
        tokens = {role: context.api.create_token(role, label=f"web {role}")[0] for role in ROLES}
        context.library.create(protocol_yaml, author="test")
        with LiveServer(context, live_view=live_view) as live:
            yield live, tokens
    finally:
        context.close()


@contextmanager
def chromium(viewport: dict | None = None):
    """A Playwright browser context of headless Chromium; on exit, fails if a page loaded from the network."""
    from playwright.sync_api import sync_playwright

    assert Path(CHROMIUM).exists(), "Debian's chromium is missing: run scripts/test.sh (it installs it)"
    ARTIFACTS.mkdir(exist_ok=True)
    with tempfile.TemporaryDirectory() as profile, sync_playwright() as p:
        context = p.chromium.launch_persistent_context(profile, executable_path=CHROMIUM, headless=True,
                                                       args=CHROMIUM_ARGS, accept_downloads=True,
                                                       viewport=viewport or {"width": 1200, "height": 1100})
        external = []
        context.on("request", lambda r: None if r.url.startswith(LOOPBACK) else external.append(r.url))
        yield context
        context.close()
        assert external == [], f"the dashboard loaded from the network: {external}"


def signed_in(browser, url: str, token: str, role: str | None = None):
    """A new page of the dashboard at url with token submitted in the sign-in form; with a role, once the page
    shows it signed in as that role (on the Live page)."""
    page = browser.new_page()
    page.goto(url + "/")
    page.fill("#token", token)
    page.click("#signin-form button[type=submit]")
    if role is not None:
        page.wait_for_function("r => document.getElementById('who').textContent.includes(`(${r})`)", arg=role,
                               timeout=TIMEOUT_MS)
    return page


def text(page, selector: str) -> str:
    return page.locator(selector).inner_text()


def wait_text(page, element_id: str, value: str) -> None:
    """Wait until the element's textContent is value (TIMEOUT_MS)."""
    page.wait_for_function("([id, v]) => document.getElementById(id).textContent === v", arg=[element_id, value],
                           timeout=TIMEOUT_MS)
