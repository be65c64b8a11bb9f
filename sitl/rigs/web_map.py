"""The fleet map as a process, and a headless Chromium to look at it: for the fleet demo, the
browser tests and the fleet map benchmark.

``rover-iba-fleet web`` runs as its own process (``python -m rover_iba.fleet``) on a free
loopback port with the operator's broker login in its environment, and is ended by its PID.
The browser is Debian's ``chromium`` (``/usr/bin/chromium``, apt package ``chromium``) driven
by Playwright for Python; Playwright's own browser download is never used (this machine has no
network beyond the package registries). The flags are the ones seen working here: headless, no
sandbox (we run as root), no GPU, and no background networking, which would otherwise try hosts
that a closed network refuses.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sitl.rigs.mqtt_broker import ROOT, Broker

CHROMIUM = shutil.which("chromium") or ("/usr/bin/chromium" if Path("/usr/bin/chromium").exists() else None)
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]


def browser_missing() -> str | None:
    """Why no browser test can run here, in one line; None when one can."""
    if CHROMIUM is None:
        return "no chromium: apt-get install chromium (the fleet map's browser tests need it)"
    try:
        import playwright.async_api  # noqa: F401
    except ImportError:
        return "no playwright for Python: pip install playwright (make venv installs it)"
    return None


async def launch_chromium(playwright: Any) -> Any:
    """Headless Chromium; Playwright gives every launch a fresh, temporary profile."""
    return await playwright.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS)


async def new_page(browser: Any) -> Any:
    context = await browser.new_context(viewport={"width": 1280, "height": 760}, device_scale_factor=1)
    return await context.new_page()


@dataclass
class WebMapProcess:
    proc: subprocess.Popen[str]
    url: str
    log_path: Path

    def log(self) -> str:
        return self.log_path.read_text(errors="replace") if self.log_path.exists() else ""

    def stop(self, timeout_s: float = 10.0) -> int:
        """SIGTERM by PID (a clean exit says goodbye to the broker), SIGKILL if it hangs."""
        if self.proc.poll() is None:
            os.kill(self.proc.pid, signal.SIGTERM)
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                os.kill(self.proc.pid, signal.SIGKILL)
                self.proc.wait(5)
        if self.proc.stdout is not None:
            self.proc.stdout.close()
        return int(self.proc.returncode)


def start_web_map(broker: Broker, workdir: Path, *args: str, user: str = "operator",
                  timeout_s: float = 30.0) -> WebMapProcess:
    """``rover-iba-fleet --mqtt URL web --listen 127.0.0.1:0 ARGS``; returns once it prints its URL."""
    log = workdir / f"web-map-{time.monotonic_ns()}.log"
    cmd = [sys.executable, "-m", "rover_iba.fleet", "--mqtt", broker.url, "web", "--listen", "127.0.0.1:0", *args]
    with open(log, "w") as err:
        proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=err, text=True,
                                env={**os.environ, **broker.env(user)})
    assert proc.stdout is not None
    deadline = time.monotonic() + timeout_s
    line = ""
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        if line.startswith("rover-iba-fleet web: http"):
            return WebMapProcess(proc, line.split()[2], log)
    proc.kill()
    proc.wait(5)
    raise RuntimeError(f"the fleet map did not start ({line.strip()!r}): {log.read_text(errors='replace')[-2000:]}")


def write_passwd(path: Path, user: str, password: str) -> Path:
    """A fleet map password file, written by ``rover-iba-fleet passwd`` itself (fast hashing:
    the file lives only as long as a demo or test)."""
    subprocess.run([sys.executable, "-m", "rover_iba.fleet", "passwd", str(path), user, "--iterations", "10000"],
                   cwd=ROOT, input=password + "\n", text=True, check=True, capture_output=True)
    return path


async def log_in(page: Any, url: str, user: str, password: str) -> None:
    """Through the login form, as a person would."""
    await page.goto(url)
    await page.fill("input[name=user]", user)
    await page.fill("input[name=password]", password)
    await page.click("button[type=submit]")
    await page.wait_for_function("() => window.fleetMap && document.getElementById('link').textContent === 'live'",
                                 timeout=30_000)
