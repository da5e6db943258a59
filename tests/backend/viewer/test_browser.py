"""Headless Chromium loads the view through the authenticating proxy; the rendered pixels must
show the arm and both stiffness ellipses in their distinct colours. The screenshot is saved as
``artifacts/viewer.png`` (a test artifact; ``artifacts/`` is gitignored)."""

from __future__ import annotations

import asyncio
import os
from pathlib import Path

import numpy as np
import pytest
from numpy.typing import NDArray

from tests.backend.viewer.conftest import Running

CHROMIUM = Path("/usr/bin/chromium")
ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
ARTIFACTS = Path(__file__).resolve().parents[3] / "artifacts"
VIEWPORT = {"width": 1400, "height": 1000}
PANEL_PX = 420  # the control panel floats on the right; the scene is judged left of it

pytestmark = [
    pytest.mark.timeout(300),
    # Skipped on a developer machine without Chromium; in CI (.ci/run installs it) never.
    pytest.mark.skipif(
        not CHROMIUM.exists() and os.environ.get("CI") != "true",
        reason="needs /usr/bin/chromium (apt-get install -y chromium)",
    ),
]


def _masks(rgb: NDArray[np.int_]) -> dict[str, NDArray[np.bool_]]:
    """Pixel classes by hue (the renderer's colour management shifts exact RGB values)."""
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    return {
        "requested (blue)": (b > 170) & (r < 90) & (b - g > 70),
        "achieved (orange)": (r > 200) & (g > 90) & (g < 190) & (b < 90),
        "arm (dark)": (r < 70) & (g < 75) & (b < 90) & (b - r < 40),
    }


async def _shoot(running: Running, path: Path, legend_text: str = "Requested (blue)") -> None:
    from playwright.async_api import async_playwright

    async with async_playwright() as p:
        browser = await p.chromium.launch(executable_path=str(CHROMIUM), args=ARGS)
        try:
            page = await browser.new_page(viewport=VIEWPORT)  # type: ignore[arg-type]
            # Unauthenticated: the page itself is refused.
            response = await page.goto(f"http://127.0.0.1:{running.port}/viewer/view")
            assert response is not None
            assert response.status == 401
            await page.goto(f"http://127.0.0.1:{running.port}/login")
            await page.wait_for_selector("canvas", timeout=90_000)
            await page.get_by_text(legend_text).first.wait_for(timeout=90_000)
            await page.wait_for_timeout(2_500)  # a few frames of the moving arm
            # Headless Chromium renders WebGL in software; viser says so in a notification.
            await page.add_style_tag(content=".mantine-Notification-root{display:none!important}")
            await page.wait_for_timeout(300)
            await page.screenshot(path=str(path))
        finally:
            await browser.close()


def test_view_shows_arm_and_both_ellipses(running: Running) -> None:
    from PIL import Image

    ARTIFACTS.mkdir(exist_ok=True)
    path = ARTIFACTS / "viewer.png"
    asyncio.run(_shoot(running, path))
    rgb = np.asarray(Image.open(path).convert("RGB")).astype(int)
    scene = rgb[:, : VIEWPORT["width"] - PANEL_PX]
    counts = {name: int(mask.sum()) for name, mask in _masks(scene).items()}
    assert all(n > 300 for n in counts.values()), counts
    # Both ellipses are drawn about p0, close to each other (not a stray colour elsewhere).
    masks = _masks(scene)
    centres = {
        name: np.argwhere(masks[name]).mean(axis=0)
        for name in ("requested (blue)", "achieved (orange)")
    }
    a, b = centres.values()
    assert float(np.hypot(*(a - b))) < 60.0, centres


def _exercise_masks(rgb: NDArray[np.int_]) -> dict[str, NDArray[np.bool_]]:
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    return {
        "path (teal)": (r < 90) & (g > 110) & (g < 190) & (b > 110) & (b < 190) & (abs(g - b) < 30),
        "current target (gold)": (r > 190) & (g > 150) & (g < 225) & (b < 90),
        "moving reference (cyan)": (r < 80) & (g > 120) & (b > 170) & (b - r > 120),
    }


def test_view_shows_the_exercise(running_exercise: Running) -> None:
    from PIL import Image

    ARTIFACTS.mkdir(exist_ok=True)
    path = ARTIFACTS / "viewer-exercise.png"
    asyncio.run(_shoot(running_exercise, path, legend_text="Reaching (assist-as-needed)"))
    rgb = np.asarray(Image.open(path).convert("RGB")).astype(int)
    scene = rgb[:, : VIEWPORT["width"] - PANEL_PX]
    counts = {name: int(mask.sum()) for name, mask in _exercise_masks(scene).items()}
    assert all(n > 150 for n in counts.values()), counts
