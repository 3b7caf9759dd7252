"""The console in a real browser: headless Chromium loads it and takes a screenshot.

The screenshot (kept as ``artifacts/console_chromium.png``) must show the 3D
view with the robot in it -- the G1's dark and silver primitives against the
light floor -- and the panels: the head camera image (not the black
placeholder) and the red e-stop button.
"""

from __future__ import annotations

import shutil
import socket
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

import ulc_teleop
from ulc_teleop.ui.console import SimConsole

pytestmark = pytest.mark.timeout(200)

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
ARTIFACTS = Path(ulc_teleop.__file__).resolve().parents[1] / "artifacts"
WIDTH, HEIGHT = 1280, 800
# Layout at 1280x800: the robot panel docked left (330 px), the controls docked right (~320 px).
VIEW = (slice(120, 760), slice(360, 940))  # rows, columns inside the 3D canvas
LEFT_PANEL = (slice(0, HEIGHT), slice(0, 330))
RIGHT_PANEL = (slice(0, HEIGHT), slice(960, WIDTH))


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def solid(mask: np.ndarray, radius: int = 2) -> np.ndarray:
    """Pixels whose whole (2r+1)^2 neighbourhood is in ``mask`` (an erosion): drops lines and edges."""
    out = mask.copy()
    for dy in range(-radius, radius + 1):
        for dx in range(-radius, radius + 1):
            out &= np.roll(mask, (dy, dx), axis=(0, 1))
    return out


def screenshot(url: str, path: Path, profile: Path, budget_ms: int = 4000) -> bool:
    """One headless screenshot; False when Chromium hangs (virtual time can stall behind the live websocket)."""
    command = [
        CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--enable-unsafe-swiftshader",
        "--disable-background-networking", "--no-first-run", f"--user-data-dir={profile}",
        f"--screenshot={path}", f"--window-size={WIDTH},{HEIGHT}", f"--virtual-time-budget={budget_ms}", url,
    ]
    try:
        result = subprocess.run(command, capture_output=True, text=True, timeout=45)
    except subprocess.TimeoutExpired:
        return False
    assert result.returncode == 0 and path.exists(), f"chromium failed ({result.returncode}): {result.stderr[-2000:]}"
    return True


@pytest.mark.skipif(not Path(CHROMIUM).exists(), reason="chromium not installed (scripts/setup.sh --test)")
def test_console_renders_in_chromium(tmp_path):
    ARTIFACTS.mkdir(exist_ok=True)
    png = ARTIFACTS / "console_chromium.png"
    png.unlink(missing_ok=True)
    with SimConsole(port=free_port(), controller="baseline", scene="tabletop") as sim:
        console = sim.console
        deadline = time.monotonic() + 15.0
        while time.monotonic() < deadline and not (console.camera_rate > 0 and console.operator.retargeter is not None):
            time.sleep(0.1)
        console.toggle_hands()  # gizmos and ghosts at the palms, so the screenshot shows them too
        assert console.operator.hands_engaged, console.operator.retargeter_error
        # On a loaded machine the app may not have painted within the first virtual-time budget, or Chromium
        # may stall: retry, longer.
        pixels, hung = np.zeros((HEIGHT, WIDTH, 3), dtype=np.int16), 0
        for attempt, budget in enumerate((4000, 9000, 6000)):
            if not screenshot(console.url, png, tmp_path / f"chromium-profile-{attempt}", budget):
                hung += 1
                continue
            pixels = np.asarray(Image.open(png).convert("RGB")).astype(np.int16)
            if pixels.std() > 25:
                break

    assert pixels.shape == (HEIGHT, WIDTH, 3)
    assert hung < 3, "chromium hung on all three attempts (45 s each)"
    assert pixels.std() > 25, "screenshot is (nearly) blank"

    value, spread = pixels.max(axis=-1), pixels.max(axis=-1) - pixels.min(axis=-1)
    neutral = spread < 28  # grey: the robot's dark and silver, not the wood, the boxes or the blue UI
    dark = solid(neutral & (value < 90))[VIEW]  # solid: thin grid lines do not count
    silver = solid(neutral & (value > 120) & (value < 215))[VIEW]
    rows, cols = np.nonzero(dark)
    assert dark.sum() > 500, f"only {dark.sum()} dark robot pixels in the 3D view"
    assert np.ptp(rows) < 500 and np.ptp(cols) < 300, "dark pixels are not one robot-sized cluster"
    around = (slice(max(rows.min() - 20, 0), rows.max() + 20), slice(max(cols.min() - 20, 0), cols.max() + 20))
    assert silver[around].sum() > 500, f"only {silver[around].sum()} silver pixels on the robot"

    # panels: the head camera shows the sim (not the black placeholder), text on the panels, the red e-stop
    camera, camera_value = pixels[90:320, 12:322], value[90:320, 12:322]
    assert camera.mean() > 40 and camera.std() > 15, "head camera image missing (black placeholder?)"
    assert (camera_value > 235).mean() < 0.2, "head camera image missing (blank panel)"
    assert (value[330:HEIGHT, 0:330] < 80).sum() > 2000, "no status text under the camera"
    red = pixels[RIGHT_PANEL]
    red_button = (red[..., 0] > 200) & (red[..., 1] < 120) & (red[..., 2] < 120)
    assert red_button.sum() > 3000, "e-stop button not visible"
