"""Open report.html in headless Chromium: images decoded, console quiet, sections present, a screenshot.

A probe script goes into a copy of the page (the report itself stays script-free); it records
errors from the start and, at load, writes what it found into the DOM that --dump-dom prints."""

from __future__ import annotations

import html
import json
import re
import shutil
import subprocess
from pathlib import Path

PROBE = """<script>
window.__errors = [];
window.addEventListener('error',
                        e => __errors.push(String(e.message || (e.target && e.target.alt) || 'load error')), true);
const __consoleError = console.error;
console.error = (...a) => { __errors.push(a.join(' ')); __consoleError(...a); };
window.addEventListener('load', () => {
  const imgs = [...document.images];
  const found = {images: imgs.length, broken: imgs.filter(i => !(i.complete && i.naturalWidth > 0)).map(i => i.alt),
                 errors: __errors, sections: [...document.querySelectorAll('h2')].map(h => h.textContent)};
  const pre = document.createElement('pre');
  pre.id = 'probe';
  pre.textContent = JSON.stringify(found);
  document.body.appendChild(pre);
});
</script>"""


def chromium() -> str | None:
    return next((p for p in map(shutil.which, ("chromium", "chromium-browser", "google-chrome")) if p), None)


def _headless(browser: str, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [browser, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars", *args],
        capture_output=True,
        text=True,
        timeout=120,
    )


def inspect(browser: str, report: Path, work: Path) -> dict:
    """{images, broken, errors, sections} of the page as Chromium loaded it."""
    probed = work / "probe.html"
    probed.write_text(report.read_text().replace("<head>", "<head>" + PROBE, 1))
    res = _headless(browser, "--virtual-time-budget=10000", "--dump-dom", probed.resolve().as_uri())
    match = re.search(r'<pre id="probe">(.*?)</pre>', res.stdout, re.S)
    assert match, f"the probe did not run: {res.stderr[-1500:]}"
    return json.loads(html.unescape(match.group(1)))


def screenshot(browser: str, report: Path, png: Path, size: str = "1200,3000") -> Path:
    _headless(browser, f"--window-size={size}", f"--screenshot={png.resolve()}", report.resolve().as_uri())
    return png
