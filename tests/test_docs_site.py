"""The documentation site (`make site`: docs/_build/html), checked as a reader meets it: every
internal link and anchor resolves, every public name has its API page, and in a real browser
(Debian's Chromium, driven through Selenium and Debian's chromium-driver) every page loads
with no console error and no missing resource, the search finds the main functions, and
every gallery picture is displayed. Screenshots of three pages at desktop and phone widths go
to docs/_build/screenshots/ for review.

Without a built site or a browser these tests skip, except under CI (``SHAPEMATCH_CI=1``, set
by .ci/run), where they fail."""

from __future__ import annotations

import functools
import http.server
import importlib
import os
import threading
from html.parser import HTMLParser
from pathlib import Path
from urllib.parse import unquote, urljoin, urlparse

import pytest
from site_modules import API_MODULES

ROOT = Path(__file__).resolve().parents[1]
SITE = ROOT / "docs" / "_build" / "html"
SHOTS = ROOT / "docs" / "_build" / "screenshots"
CHROMIUM, DRIVER = Path("/usr/bin/chromium"), Path("/usr/bin/chromedriver")
IN_CI = os.environ.get("SHAPEMATCH_CI") == "1"


def missing(what: str) -> None:
    if IN_CI:
        pytest.fail(f"{what} (CI builds the site with `make site` before this test)")
    pytest.skip(what)


@pytest.fixture(scope="module")
def site() -> Path:
    if not (SITE / "index.html").exists():
        missing(f"no site at {SITE}: run `make site`")
    return SITE


def pages(site: Path) -> list[Path]:
    """Every page of the site: not the Rust crate's (cargo's own output), nor the templates
    and sources among its static files."""
    skip = {"rust", "_static", "_sources", "_downloads"}
    return sorted(p for p in site.rglob("*.html") if not skip & set(p.relative_to(site).parts))


class _Links(HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.ids: set[str] = set()
        self.refs: list[str] = []

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if a.get("id"):
            self.ids.add(a["id"])
        if tag == "a" and a.get("name"):
            self.ids.add(a["name"])
        for key in ("href", "src"):
            if a.get(key) and not (tag == "link" and a.get("rel") == "preconnect"):
                self.refs.append(a[key])


@functools.cache
def parsed(path: Path) -> _Links:
    p = _Links()
    p.feed(path.read_text(encoding="utf-8"))
    return p


def test_every_internal_link_and_anchor_resolves(site):
    broken = []
    for page in pages(site):
        for ref in parsed(page).refs:
            url = urlparse(ref)
            if url.scheme or url.netloc or ref.startswith(("mailto:", "javascript:")):
                continue  # external: not fetched
            target = page if not url.path else (page.parent / unquote(url.path)).resolve()
            if target.is_dir():
                target = target / "index.html"
            if not target.exists():
                broken.append(f"{page.relative_to(site)}: {ref} (no file)")
            elif url.fragment and target.suffix == ".html":
                if unquote(url.fragment) not in parsed(target).ids:
                    broken.append(f"{page.relative_to(site)}: {ref} (no anchor)")
    assert not broken, "\n".join(broken[:40])


def test_every_public_name_has_its_api_page(site):
    absent = []
    for module in API_MODULES:
        for name in importlib.import_module(module).__all__:
            if name.startswith("_"):
                continue  # __version__: the site's own version
            if not (site / "api" / "generated" / f"{module}.{name}.html").exists():
                absent.append(f"{module}.{name}")
    assert not absent, absent


def test_the_command_line_reference_has_every_command(site):
    from shapematch.cli import main

    text = (site / "cli.html").read_text(encoding="utf-8")
    for command in main.commands:
        assert f'id="shapematch-{command}"' in text, command


# --- in the browser -----------------------------------------------------------------------


#: Requests the server could not answer (a missing page, picture, script or font).
FAILED_REQUESTS: list[str] = []


class _Quiet(http.server.SimpleHTTPRequestHandler):
    def log_message(self, *args):
        pass

    def send_error(self, code, message=None, explain=None):
        FAILED_REQUESTS.append(f"{code} {self.path}")
        super().send_error(code, message, explain)


@pytest.fixture(scope="module")
def served(site):
    handler = functools.partial(_Quiet, directory=str(site))
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    yield f"http://127.0.0.1:{server.server_address[1]}/"
    server.shutdown()


@pytest.fixture(scope="module")
def browser():
    if not (CHROMIUM.exists() and DRIVER.exists()):
        missing("Debian's chromium and chromium-driver are not installed: run `make docs-deps`")
    try:
        from selenium import webdriver
        from selenium.webdriver.chrome.service import Service
    except ImportError:
        missing("selenium is not installed (requirements-docs.txt)")

    options = webdriver.ChromeOptions()
    options.binary_location = str(CHROMIUM)
    for flag in (
        "--headless=new",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--window-size=1280,900",
    ):
        options.add_argument(flag)
    options.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    driver = webdriver.Chrome(service=Service(str(DRIVER)), options=options)
    driver.set_page_load_timeout(60)
    yield driver
    driver.quit()


def console_errors(driver) -> list[str]:
    return [e["message"] for e in driver.get_log("browser") if e["level"] == "SEVERE"]


def test_every_page_loads_without_errors_or_missing_resources(site, served, browser):
    FAILED_REQUESTS.clear()
    bad = []
    for page in pages(site):
        rel = page.relative_to(site).as_posix()
        browser.get(urljoin(served, rel))
        errors = console_errors(browser)
        if errors:
            bad.append(f"{rel}: {errors}")
    assert not FAILED_REQUESTS, FAILED_REQUESTS[:40]
    assert not bad, "\n".join(bad[:40])


#: Waits for MathJax 2 to finish typesetting the page; then, how many of Sphinx's maths
#: elements hold no typeset maths, and whether MathJax reported a processing error.
_TYPESET = """
const done = arguments[arguments.length - 1];
if (typeof MathJax === "undefined") { done("MathJax did not load"); return; }
MathJax.Hub.Queue(() => done([
    [...document.querySelectorAll(".math")].filter(m => !m.querySelector(".MathJax_CHTML"))
        .length,
    document.body.innerText.includes("Math Processing Error"),
]));
"""


def test_every_formula_is_typeset(site, served, browser):
    """MathJax (local) typesets every formula of every page that has one, loading nothing
    that is missing (its output and fonts load only once there is maths to show)."""
    FAILED_REQUESTS.clear()
    browser.set_script_timeout(60)
    bad, with_maths = [], 0
    for page in pages(site):
        if 'class="math' not in page.read_text(encoding="utf-8"):
            continue
        with_maths += 1
        rel = page.relative_to(site).as_posix()
        browser.get(urljoin(served, rel))
        result = browser.execute_async_script(_TYPESET)
        errors = console_errors(browser)
        if result != [0, False] or errors:
            bad.append(f"{rel}: {result} {errors}")
    assert with_maths >= 3  # the guides and the guarantees have formulae
    assert not FAILED_REQUESTS, FAILED_REQUESTS[:40]
    assert not bad, "\n".join(bad[:40])


@pytest.mark.parametrize("name", ["align", "superpose", "icp", "procrustes"])
def test_the_search_finds_the_main_functions(served, browser, name):
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support import expected_conditions as seen
    from selenium.webdriver.support.ui import WebDriverWait

    browser.get(urljoin(served, f"search.html?q={name}"))
    links = WebDriverWait(browser, 30).until(
        seen.presence_of_all_elements_located((By.CSS_SELECTOR, "#search-results li a"))
    )
    target = f"api/generated/shapematch.{name}.html"
    hrefs = [a.get_attribute("href") for a in links]
    hit = next((h for h in hrefs if h and urlparse(h).path.endswith(target)), None)
    assert hit, hrefs[:10]
    browser.get(hit)
    assert name in browser.title


def test_every_gallery_picture_is_displayed(site, served, browser):
    gallery = sorted((site / "gallery").glob("*.html"))
    assert gallery
    shown = 0
    for page in gallery:
        browser.get(urljoin(served, page.relative_to(site).as_posix()))
        sizes = browser.execute_script(
            "return [...document.images].map(i => [i.src, i.complete, i.naturalWidth,"
            " i.naturalHeight]);"
        )
        for src, complete, w, h in sizes:
            assert complete and w > 0 and h > 0, f"{page.name}: {src} not displayed"
            shown += 1
    assert shown >= 3


def test_screenshots_for_review(served, browser):
    SHOTS.mkdir(parents=True, exist_ok=True)
    for rel in ("index.html", "guides/aligning.html", "api/generated/shapematch.align.html"):
        for label, (w, h) in {"desktop": (1280, 900), "phone": (390, 844)}.items():
            browser.set_window_size(w, h)
            browser.get(urljoin(served, rel))
            out = SHOTS / f"{rel.replace('/', '_').removesuffix('.html')}-{label}.png"
            assert browser.save_screenshot(str(out)) and out.stat().st_size > 0
    browser.set_window_size(1280, 900)
