"""A screenshot of a local HTML file in headless Chromium (to check a report renders, or to share a
preview of it).  Chromium is optional: without it, a clear error says how to install it."""

from __future__ import annotations

import shutil
import subprocess
import tempfile
from pathlib import Path

from ..core.errors import IcenavError

CANDIDATES = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable", "chrome")


class BrowserError(IcenavError):
    """No headless browser, or it failed to render."""


def find_chromium() -> str | None:
    for name in CANDIDATES:
        p = shutil.which(name)
        if p:
            return p
    return None


def screenshot(html: str | Path, png: str | Path, width: int = 1400, height: int = 5000, timeout: float = 120.0) -> Path:
    """Render ``html`` (a file on disk, opened as file://, no network) and write ``png``."""
    exe = find_chromium()
    if exe is None:
        raise BrowserError("no Chromium found for the screenshot (Debian: apt-get install chromium)")
    html, png = Path(html).resolve(), Path(png).resolve()
    png.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="icenav-chromium-") as prof:
        # flags: no sandbox (root in containers), no GPU, and no background networking (closed networks
        # refuse Chromium's own connections, many at a time)
        cmd = [exe, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
               "--disable-background-networking", "--disable-component-update", "--disable-sync",
               "--hide-scrollbars", f"--user-data-dir={prof}", f"--window-size={width},{height}",
               f"--screenshot={png}", html.as_uri()]
        try:
            r = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
        except subprocess.TimeoutExpired:
            raise BrowserError(f"{html}: Chromium did not finish rendering in {timeout:.0f} s") from None
    if not png.is_file():
        last = (r.stderr.strip().splitlines() or ["no output"])[-1]
        raise BrowserError(f"{html}: Chromium wrote no screenshot (exit {r.returncode}: {last})")
    return png
