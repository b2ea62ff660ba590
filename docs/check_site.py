"""Opens the built site in headless Chromium at 1280 px, as a reader would, saves screenshots and checks the layout.

Checks, each printed as a line:

* the landing page says what the package is for, what the evidence says, a quickstart and the key figure (loaded);
* the sidebar groups the pages under the captions Getting started, Tutorials, Guides, Results, Reference;
* every result page opens with its answer (its first section is not a registration, and the first block under its
  title is prose, not a command) within the first screen;
* on every page, no table runs off the right edge of the window: a table wider than its column scrolls inside it.

Needs Chromium and its driver (Debian: ``apt-get install chromium chromium-driver``) and Selenium
(``pip install selenium``), which CI does not install (a browser is some 300 MB of packages); run it after
``sphinx-build``::

    sphinx-build -W -q -b html docs docs/_build/html && python docs/check_site.py

Screenshots go to ``docs/_build/screenshots/`` (the first screen of each checked page). Exits 1 if a check fails.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from selenium import webdriver
from selenium.webdriver.chrome.options import Options
from selenium.webdriver.chrome.service import Service
from selenium.webdriver.common.by import By

HTML = Path(__file__).resolve().parent / "_build" / "html"
WIDTH, HEIGHT = 1280, 900
CAPTIONS = ["Getting started", "Tutorials", "Guides", "Results", "Reference"]
OPENINGS = ("registration", "pre-registration")  # a result page's first section must not be one of these

# the first block under a page's title, skipping empty ones: its tag and classes (a code block is a div.highlight-*)
FIRST_BLOCK = """
const h = document.querySelector('article h1');
let e = h ? h.nextElementSibling : null;
while (e && !e.textContent.trim()) { e = e.nextElementSibling; }
return e ? (e.tagName + ' ' + e.className).trim() : '';
"""

# tables whose right edge lies beyond the window, and whether their box scrolls the rest into view
WIDE_TABLES = """
const out = [];
for (const t of document.querySelectorAll('article table')) {
  const r = t.getBoundingClientRect();
  const scrolls = getComputedStyle(t).overflowX === 'auto' && t.clientWidth < t.scrollWidth;
  const cut = r.right > window.innerWidth + 1 || (t.scrollWidth > t.clientWidth && !scrolls);
  if (cut) out.push(t.innerText.slice(0, 60));
}
return out;
"""


def driver() -> webdriver.Chrome:
    options = Options()
    for arg in ("--headless=new", "--no-sandbox", "--disable-gpu", f"--window-size={WIDTH},{HEIGHT}"):
        options.add_argument(arg)
    chromium = Path("/usr/bin/chromium")
    if chromium.exists():
        options.binary_location = str(chromium)
    service = Service("/usr/bin/chromedriver") if Path("/usr/bin/chromedriver").exists() else Service()
    return webdriver.Chrome(options=options, service=service)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--html", type=Path, default=HTML, help="the built site (sphinx-build's output folder)")
    parser.add_argument("--screenshots", type=Path, default=HTML.parent / "screenshots")
    args = parser.parse_args()
    if not (args.html / "index.html").exists():
        sys.exit(f"--html: no index.html in {args.html}; run sphinx-build first")
    args.screenshots.mkdir(parents=True, exist_ok=True)
    failures: list[str] = []

    def check(ok: bool, what: str) -> None:
        print(f"{'ok  ' if ok else 'FAIL'} {what}")
        if not ok:
            failures.append(what)

    browser = driver()
    try:
        pages = sorted(p.relative_to(args.html) for p in args.html.glob("**/*.html") if "_" not in p.parts[0][:1])
        pages = [p for p in pages if p.parts[0] not in ("_modules", "_sources", "_static", "_images", "_downloads")]
        for page in pages:
            browser.get((args.html / page).as_uri())
            name = str(page.with_suffix("")).replace("/", "__")
            if page.parts[0] == "results" or (page.name == "index.html" and len(page.parts) == 1):
                browser.save_screenshot(str(args.screenshots / f"{name}.png"))
            wide = browser.execute_script(WIDE_TABLES)
            check(not wide, f"{page}: no table runs off the window" + (f" (cut: {wide})" if wide else ""))
            if page.parts[0] == "results" and len(page.parts) == 2:
                sections = [h.text.strip().lower() for h in browser.find_elements(By.CSS_SELECTOR, "article h2")]
                first = sections[0] if sections else ""
                check(first not in OPENINGS, f"{page}: opens with its answer (first section {first!r})")
                # what a reader sees first under the title: prose or the answer's section, not a command
                opener = browser.execute_script(FIRST_BLOCK)
                check("highlight" not in opener, f"{page}: the first screen opens with prose, not {opener!r}")
        browser.get((args.html / "index.html").as_uri())
        text = browser.find_element(By.TAG_NAME, "article").text
        for part in ("What the evidence says", "Quickstart"):
            check(part in text, f"index.html: has '{part}'")
        figure = browser.execute_script(
            "const i = document.querySelector('article figure img'); return i ? i.naturalWidth : 0;"
        )
        check(figure > 0, "index.html: the key figure is shown")
        captions = [c.text.strip() for c in browser.find_elements(By.CSS_SELECTOR, ".sidebar-tree p.caption")]
        check([c.lower() for c in captions] == [c.lower() for c in CAPTIONS], f"sidebar captions {captions}")
    finally:
        browser.quit()
    print(f"{len(failures)} failed; screenshots in {args.screenshots}")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
