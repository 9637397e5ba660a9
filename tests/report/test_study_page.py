"""The report's HTML page in a real browser (headless Chromium through Playwright): every figure
rendered and every table has rows; a screenshot is kept. Skips where Chromium or Playwright is
absent, unless WM_BENCH_REQUIRE_BROWSER=1 (CI, where .ci/run installs both), where it fails."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest

from wm_bench.report.study import write_report

from tests.report._study import write_study

CHROMIUM = os.environ.get("WM_BENCH_CHROMIUM", "/usr/bin/chromium")
# As the machines' notes say: without the background-networking flags Chromium keeps dialling out.
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync"]
ARTIFACTS = Path(__file__).resolve().parents[2] / "outputs" / "test_artifacts"


def _browser():
    required = os.environ.get("WM_BENCH_REQUIRE_BROWSER") == "1"
    missing = None
    if not (Path(CHROMIUM).is_file() or shutil.which(CHROMIUM)):
        missing = f"no Chromium at {CHROMIUM} (apt-get install chromium)"
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        missing = missing or "no playwright (pip install playwright)"
    if missing:
        if required:
            pytest.fail(f"WM_BENCH_REQUIRE_BROWSER=1 but {missing}")
        pytest.skip(missing)
    return sync_playwright


def test_the_page_renders_every_figure_and_table(tmp_path) -> None:
    sync_playwright = _browser()
    written = write_report(write_study(tmp_path), tmp_path / "out")
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=FLAGS, headless=True)
        try:
            page = browser.new_page(viewport={"width": 1400, "height": 900})
            page.goto(written["html"].resolve().as_uri(), wait_until="load")
            widths = page.eval_on_selector_all("img", "imgs => imgs.map(i => i.complete ? i.naturalWidth : 0)")
            rows = page.eval_on_selector_all("table", "ts => ts.map(t => t.querySelectorAll('tbody tr').length)")
            shot = tmp_path / "report_page.png"
            page.screenshot(path=str(shot), full_page=True)
        finally:
            browser.close()
    assert len(widths) >= 3 and all(w > 0 for w in widths), widths
    assert len(rows) >= 5 and all(n > 0 for n in rows), rows
    assert shot.stat().st_size > 10_000
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    shutil.copy(shot, ARTIFACTS / "study_report_page.png")
