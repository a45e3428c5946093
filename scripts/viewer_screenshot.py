"""Refresh docs/viewer.png: `exoserve view` (its defaults: the right arm's panel, both arms
drawn) in Debian's headless chromium (scripts/ensure-browser), once its page has settled, with
viser's "software WebGL" notice closed. Usage: .venv/bin/python scripts/viewer_screenshot.py
[OUT.png] (default docs/viewer.png)."""

from __future__ import annotations

import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx
from selenium import webdriver
from selenium.webdriver.chrome.options import Options
from selenium.webdriver.chrome.service import Service

ROOT = Path(__file__).resolve().parents[1]
# A window tall enough for the whole panel down to the pressure bars and their labels.
WINDOW = (1400, 1450)
CLOSE_NOTICES = """
const buttons = [...document.querySelectorAll('button')].filter(b => b.closest('[class*=Notification]'));
buttons.forEach(b => b.click());
return buttons.length;"""


def main() -> None:
    out = Path(sys.argv[1]) if len(sys.argv) > 1 else ROOT / "docs" / "viewer.png"
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    view = subprocess.Popen(
        [sys.executable, "-m", "exoserve.cli", "view", "--port", str(port)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        deadline = time.monotonic() + 120
        while True:
            try:
                httpx.get(f"http://127.0.0.1:{port}/", timeout=5)
                break
            except httpx.TransportError:
                if time.monotonic() > deadline or view.poll() is not None:
                    raise SystemExit("exoserve view did not serve its page") from None
                time.sleep(0.2)
        options = Options()
        for arg in (
            "--headless=new",
            "--no-sandbox",
            "--disable-dev-shm-usage",
            f"--window-size={WINDOW[0]},{WINDOW[1]}",
            "--use-angle=swiftshader",  # WebGL without a GPU
            "--enable-unsafe-swiftshader",
            "--hide-scrollbars",
        ):
            options.add_argument(arg)
        options.binary_location = shutil.which("chromium")
        driver = webdriver.Chrome(service=Service(shutil.which("chromedriver")), options=options)
        try:
            driver.get(f"http://127.0.0.1:{port}")
            deadline = time.monotonic() + 60
            while "Connected" not in driver.page_source and time.monotonic() < deadline:
                time.sleep(0.2)
            time.sleep(4)  # the scene and the panel drawn
            for _ in range(20):
                if driver.execute_script(CLOSE_NOTICES) == 0:
                    break
                time.sleep(0.5)
            time.sleep(2)  # the notice's closing animation
            driver.save_screenshot(str(out))
        finally:
            driver.quit()
    finally:
        view.terminate()
        view.wait(timeout=30)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
