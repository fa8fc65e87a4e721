"""Open a report in a real browser: headless Chromium, driven by Playwright.

Usage::

    python -m sb3_toss.browser report/report.html --screenshot report/screenshot.png

It loads the page from disk, then checks what a reader would see: every ``<img>`` decoded
(``complete`` with a natural width), no request that failed, no error on the console, in a
full-page screenshot every image's area painted with more than the page's background, and
the page no wider than the window. Exit code 0 when all hold, 1 with a line per problem
otherwise, 2 for bad input (no such page, no browser). Needs the ``browser`` extra
(Playwright's Python package) and a Chromium on ``PATH`` (Debian's ``chromium`` package, for
instance) or named by ``SB3_TOSS_CHROMIUM``; Playwright's own browser downloads are never
used.
"""

from __future__ import annotations

import argparse
import io
import os
import shutil
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sb3_toss.commands.pt_table import check_output
from sb3_toss.errors import UsageError

CHROMIUM_NAMES = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")
#: An image whose area in the screenshot has fewer pixels than this off the page's
#: background counts as not painted (a decoded but blank figure would be caught too).
MIN_PAINTED = 0.01


@dataclass
class PageCheck:
    """What the browser saw of one page."""

    images: int = 0
    broken: list[str] = field(default_factory=list)
    unpainted: list[str] = field(default_factory=list)
    failed_requests: list[str] = field(default_factory=list)
    console_errors: list[str] = field(default_factory=list)
    size: tuple[int, int] = (0, 0)  # screenshot width, height in pixels
    width: int = 0  # the window's width: a wider page scrolls sideways

    @property
    def problems(self) -> list[str]:
        """One line per problem; empty when the page shows as it should."""
        return (
            [f"image not decoded: {s}" for s in self.broken]
            + [f"image not painted: {s}" for s in self.unpainted]
            + [f"request failed: {s}" for s in self.failed_requests]
            + [f"console error: {s}" for s in self.console_errors]
            + (
                [f"page wider than the window: {self.size[0]} > {self.width} px"]
                if self.size[0] > self.width
                else []
            )
        )


def find_chromium() -> str:
    """The Chromium to drive: ``SB3_TOSS_CHROMIUM``, else the first of
    :data:`CHROMIUM_NAMES` on ``PATH``."""
    named = os.environ.get("SB3_TOSS_CHROMIUM")
    if named:
        if shutil.which(named) is None:
            raise UsageError(f"SB3_TOSS_CHROMIUM={named!r} is not an executable")
        return shutil.which(named)  # type: ignore[return-value]
    for name in CHROMIUM_NAMES:
        if found := shutil.which(name):
            return found
    raise UsageError(
        "no Chromium found on PATH (tried " + ", ".join(CHROMIUM_NAMES) + "); install one "
        "(Debian: apt-get install chromium) or set SB3_TOSS_CHROMIUM"
    )


def _short(src: str) -> str:
    return src if len(src) <= 60 else src[:57] + "..."


def painted_fraction(shot: np.ndarray, box: dict[str, float]) -> float:
    """Share of the pixels inside ``box`` (CSS pixels, scale 1) that differ from the
    screenshot's corner pixel, the page's background."""
    x0, y0 = max(int(box["x"]), 0), max(int(box["y"]), 0)
    x1 = min(int(box["x"] + box["width"]), shot.shape[1])
    y1 = min(int(box["y"] + box["height"]), shot.shape[0])
    if x1 <= x0 or y1 <= y0:
        return 0.0
    area = shot[y0:y1, x0:x1, :3].astype(int)
    background = shot[0, 0, :3].astype(int)
    return float(np.mean(np.abs(area - background).sum(axis=-1) > 24))


def check_page(
    page_path: str | Path, screenshot: str | Path | None = None, width: int = 1280
) -> PageCheck:
    """Load ``page_path`` in headless Chromium and check it (see the module docstring).

    :param page_path: an HTML file
    :param screenshot: where to write the full-page PNG (kept only if given)
    :param width: the viewport's width in CSS pixels
    """
    path = Path(page_path)
    if not path.is_file():
        raise UsageError(f"no such page: {str(path)!r}")
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        raise UsageError(
            "the browser check needs Playwright: pip install -e '.[browser]'"
        ) from None
    from PIL import Image

    executable = find_chromium()
    check = PageCheck(width=width)
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=executable)
        try:
            page = browser.new_page(viewport={"width": width, "height": 800}, device_scale_factor=1)
            page.on("requestfailed", lambda r: check.failed_requests.append(_short(r.url)))
            page.on("console", lambda m: m.type == "error" and check.console_errors.append(m.text))
            page.goto(path.resolve().as_uri(), wait_until="load")
            images = page.evaluate(
                """() => Array.from(document.images).map(i => {
                    const r = i.getBoundingClientRect();
                    return {src: i.getAttribute('src') || '', ok: i.complete && i.naturalWidth > 0,
                            x: r.left + window.scrollX, y: r.top + window.scrollY,
                            width: r.width, height: r.height};
                })"""
            )
            png = page.screenshot(full_page=True)
        finally:
            browser.close()
    shot = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))
    check.images = len(images)
    check.size = (shot.shape[1], shot.shape[0])
    for image in images:
        if not image["ok"]:
            check.broken.append(_short(image["src"]))
        elif painted_fraction(shot, image) < MIN_PAINTED:
            check.unpainted.append(_short(image["src"]))
    if screenshot is not None:
        try:
            Path(screenshot).write_bytes(png)
        except OSError as exc:
            raise UsageError(f"screenshot {str(screenshot)!r} cannot be written: {exc}") from None
    return check


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m sb3_toss.browser", description="Open a report in headless Chromium."
    )
    parser.add_argument("page", help="the HTML file (e.g. report/report.html)")
    parser.add_argument("--screenshot", help="write the full-page screenshot here (PNG)")
    parser.add_argument("--width", type=int, default=1280, help="viewport width (CSS px)")
    args = parser.parse_args(argv)
    try:
        if args.width < 320:
            raise UsageError(f"--width must be at least 320, got {args.width}")
        if args.screenshot and not Path(args.screenshot).parent.is_dir():
            raise UsageError(f"--screenshot: no such folder: {str(Path(args.screenshot).parent)!r}")
        # A folder, or a place that cannot be written, is refused before the browser runs.
        check_output(args.screenshot, "--screenshot")
        check = check_page(args.page, args.screenshot, args.width)
    except UsageError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    for line in check.problems:
        print(line)
    print(
        f"{args.page}: {check.images} image(s), {len(check.problems)} problem(s); "
        f"screenshot {check.size[0]} x {check.size[1]} px"
        + (f" in {args.screenshot}" if args.screenshot else "")
    )
    return 1 if check.problems else 0


if __name__ == "__main__":
    sys.exit(main())
