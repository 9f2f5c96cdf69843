#!/usr/bin/env python3
"""Loads a page in headless Chromium (Debian's chromium + chromium-driver,
driven by Selenium) and reports what a person would see, as one JSON line:
the browser console's messages, the title, element counts, and whether the
screenshot (saved to SCREENSHOT) has content.

    page_check.py FILE.html SCREENSHOT.png

Nothing is fetched: Chromium runs with its background networking off, so a
page that needed the network would show it as console errors.
"""

import json
import struct
import sys
import tempfile
import zlib

from selenium import webdriver
from selenium.webdriver.chrome.service import Service


def png_pixels(data):
    """(width, height, rows of RGB(A) bytes) of an 8-bit, non-interlaced PNG."""
    assert data[:8] == b"\x89PNG\r\n\x1a\n", "not a PNG"
    pos, idat, width, height, channels = 8, b"", 0, 0, 0
    while pos < len(data):
        (length,) = struct.unpack(">I", data[pos : pos + 4])
        kind = data[pos + 4 : pos + 8]
        body = data[pos + 8 : pos + 8 + length]
        if kind == b"IHDR":
            width, height, depth, color, _, _, interlace = struct.unpack(">IIBBBBB", body)
            assert depth == 8 and interlace == 0, "8-bit non-interlaced only"
            channels = {2: 3, 6: 4}[color]
        elif kind == b"IDAT":
            idat += body
        pos += 12 + length
    raw = zlib.decompress(idat)
    stride = width * channels
    rows, prev = [], bytearray(stride)
    for y in range(height):
        f = raw[y * (stride + 1)]
        line = bytearray(raw[y * (stride + 1) + 1 : (y + 1) * (stride + 1)])
        for i in range(stride):
            a = line[i - channels] if i >= channels else 0
            b = prev[i]
            c = prev[i - channels] if i >= channels else 0
            if f == 1:
                line[i] = (line[i] + a) & 255
            elif f == 2:
                line[i] = (line[i] + b) & 255
            elif f == 3:
                line[i] = (line[i] + (a + b) // 2) & 255
            elif f == 4:
                p = a + b - c
                pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
                pred = a if pa <= pb and pa <= pc else (b if pb <= pc else c)
                line[i] = (line[i] + pred) & 255
        rows.append(bytes(line))
        prev = line
    return width, height, channels, rows


def main():
    page, shot = sys.argv[1], sys.argv[2]
    opts = webdriver.ChromeOptions()
    opts.binary_location = "/usr/bin/chromium"
    for flag in (
        "--headless=new",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--window-size=1200,1600",
        "--user-data-dir=" + tempfile.mkdtemp(prefix="fractune-chromium-"),
    ):
        opts.add_argument(flag)
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    driver = webdriver.Chrome(service=Service("/usr/bin/chromedriver"), options=opts)
    try:
        driver.get("file://" + page)
        state = driver.execute_script("return document.readyState")
        title = driver.title
        counts = driver.execute_script(
            """return {
                svg: document.querySelectorAll('svg').length,
                svg_drawn: [...document.querySelectorAll('svg')].filter(s => s.getBoundingClientRect().width > 200 && s.getBoundingClientRect().height > 100).length,
                check_rows: document.querySelectorAll('#checks tr').length,
                failed_checks: document.querySelectorAll('#checks td.fail').length,
                status: (document.getElementById('status') || {}).textContent || null,
                gate: (document.getElementById('gate') || {}).textContent || null,
                validation: (document.getElementById('validation') || {}).textContent || null,
                external: [...document.querySelectorAll('[src],[href]')].map(e => e.getAttribute('src') || e.getAttribute('href')),
                height: document.documentElement.scrollHeight
            }"""
        )
        console = [
            {"level": e.get("level"), "message": e.get("message")}
            for e in driver.get_log("browser")
        ]
        # The whole page in one screenshot.
        driver.set_window_size(1200, min(int(counts["height"]) + 140, 12000))
        png = driver.get_screenshot_as_png()
    finally:
        driver.quit()
    with open(shot, "wb") as f:
        f.write(png)
    width, height, channels, rows = png_pixels(png)
    white = (255, 255, 255)
    ink, colors = 0, set()
    for y in range(0, height, 4):
        row = rows[y]
        for x in range(0, width, 4):
            px = tuple(row[x * channels : x * channels + 3])
            colors.add(px)
            if sum(abs(p - q) for p, q in zip(px, white)) > 60:
                ink += 1
    sampled = ((height + 3) // 4) * ((width + 3) // 4)
    print(
        json.dumps(
            {
                "ready_state": state,
                "title": title,
                "console": console,
                "screenshot": {
                    "width": width,
                    "height": height,
                    "ink_share": ink / sampled,
                    "colors": len(colors),
                },
                **counts,
            }
        )
    )


if __name__ == "__main__":
    main()
