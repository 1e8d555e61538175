"""The README's screenshot of the runs table (docs/runs_table.png), taken with headless Chromium.

    python docs/runs_table_screenshot.py URL OUT.png

URL is a link `cnfctl ui` printed (the runs table of an experiment with the view `cnfctl`).
Chromium (Debian: `apt-get install chromium`) is driven over its DevTools protocol with aiohttp
(`pip install aiohttp` into any Python: no dependency of cnfctl): a fresh profile, the
shared-view banner dismissed, the viewport widened until the runs table scrolls no more (every
column, the last tag included, in the picture), then a PNG of the page. Not part of the package
or its tests.
"""

from __future__ import annotations

import asyncio
import base64
import itertools
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
import urllib.request

import aiohttp

SIZE = (1600, 600)
#: The widest viewport tried [px]: a table wider than this is cut.
MAX_WIDTH = 2600
PORT = 9333


async def call(ws, ids, method: str, **params):
    i = next(ids)
    await ws.send_str(json.dumps({"id": i, "method": method, "params": params}))
    while True:
        msg = json.loads((await ws.receive()).data)
        if msg.get("id") == i:
            if "error" in msg:
                raise RuntimeError(msg["error"])
            return msg.get("result", {})


async def js(ws, ids, expression: str):
    r = await call(ws, ids, "Runtime.evaluate", expression=expression, returnByValue=True)
    return r.get("result", {}).get("value")


def chromium() -> tuple[subprocess.Popen, str]:
    profile = tempfile.mkdtemp(prefix="chromium-")
    proc = subprocess.Popen(
        ["chromium", "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
         "--disable-background-networking", "--disable-component-update", "--no-first-run",
         "--disable-sync",
         f"--user-data-dir={profile}", f"--remote-debugging-port={PORT}",
         f"--window-size={SIZE[0]},{SIZE[1]}", "about:blank"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
    )  # fmt: skip
    for _ in range(60):
        try:
            pages = json.loads(urllib.request.urlopen(f"http://127.0.0.1:{PORT}/json").read())
            pages = [p for p in pages if p["type"] == "page"]
            if pages:
                return proc, pages[0]["webSocketDebuggerUrl"]
        except OSError:
            pass
        time.sleep(0.5)
    raise SystemExit("chromium did not start")


#: Buttons clicked before the shot, by MLflow's data-component-id: hide the shared-view banner.
CLICK = """(() => { let n = 0;
  for (const b of document.querySelectorAll('button')) {
    const id = b.getAttribute('data-component-id') || '';
    if (id === 'mlflow.experiment_page.shared_view.dismiss') { b.click(); n++; } }
  return n; })()"""


#: How many pixels the widest horizontally scrolled element hides (0: the table fits).
HIDDEN = """(() => { let most = 0;
  for (const e of document.querySelectorAll('*')) {
    const s = getComputedStyle(e).overflowX;
    if ((s === 'auto' || s === 'scroll') && e.clientWidth > 0)
      most = Math.max(most, e.scrollWidth - e.clientWidth); }
  return most; })()"""


async def widen(ws, ids) -> int:
    """Widen the viewport until no element scrolls horizontally (at most MAX_WIDTH); the width."""
    width = SIZE[0]
    for _ in range(4):
        hidden = int(await js(ws, ids, HIDDEN) or 0)
        if hidden <= 0 or width >= MAX_WIDTH:
            break
        width = min(MAX_WIDTH, width + hidden + 16)
        await call(
            ws, ids, "Emulation.setDeviceMetricsOverride",
            width=width, height=SIZE[1], deviceScaleFactor=1, mobile=False,
        )  # fmt: skip
        await asyncio.sleep(3)
    return width


async def shoot(url: str, out: str) -> None:
    proc, ws_url = chromium()
    ids = itertools.count(1)
    try:
        async with aiohttp.ClientSession() as s, s.ws_connect(ws_url, max_msg_size=0) as ws:
            await call(ws, ids, "Page.enable")
            await call(
                ws, ids, "Emulation.setDeviceMetricsOverride",
                width=SIZE[0], height=SIZE[1], deviceScaleFactor=1, mobile=False,
            )  # fmt: skip
            await call(ws, ids, "Page.navigate", url=url)
            await asyncio.sleep(15)
            print("buttons clicked:", await js(ws, ids, CLICK))
            await asyncio.sleep(4)
            print("width:", await widen(ws, ids))
            shot = await call(ws, ids, "Page.captureScreenshot", format="png")
            with open(out, "wb") as f:
                f.write(base64.b64decode(shot["data"]))
    finally:
        os.killpg(proc.pid, signal.SIGKILL)


if __name__ == "__main__":
    asyncio.run(shoot(sys.argv[1], sys.argv[2]))
