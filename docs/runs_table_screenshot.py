"""The README's screenshot of the runs table (docs/runs_table.png), taken with headless Chromium.

    python docs/runs_table_screenshot.py URL OUT.png

URL is the first link `cnfctl ui` printed (the runs table of `train` in the view `cnfctl`).
Debian's chromium is driven by playwright (`make browser` installs both, as for
tests/test_ui_browser.py): a fresh profile, a 1400×600 window, the shared-view banner dismissed,
then a PNG of the page. Not part of the package or its tests.
"""

from __future__ import annotations

import shutil
import sys
import tempfile

SIZE = {"width": 1400, "height": 600}
#: Chromium's flags: headless, no network of its own (updates, sync, QUIC).
ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
#: MLflow's button that dismisses the banner saying a shared view is shown.
DISMISS = '[data-component-id="mlflow.experiment_page.shared_view.dismiss"]'


def shoot(url: str, out: str) -> None:
    """Open ``url`` in a fresh headless Chromium, wait for the table, write a PNG to ``out``."""
    from playwright.sync_api import sync_playwright

    with tempfile.TemporaryDirectory(prefix="chromium-") as profile, sync_playwright() as p:
        ctx = p.chromium.launch_persistent_context(
            profile, executable_path=shutil.which("chromium") or "/usr/bin/chromium",
            args=ARGS, headless=True, viewport=SIZE,
        )  # fmt: skip
        page = ctx.new_page()
        page.goto(url)
        page.get_by_text("seeds_done").first.wait_for(timeout=60_000)
        page.wait_for_timeout(3000)
        for button in page.locator(DISMISS).all():
            button.click()
        page.wait_for_timeout(1000)
        page.screenshot(path=out)
        ctx.close()


if __name__ == "__main__":
    shoot(sys.argv[1], sys.argv[2])
