"""End-to-end test of `cimodel teach` in a real headless Chromium (Debian's `chromium`, driven by Playwright
with the system browser): the app on a free local port, three gestures of two shapes drawn with real mouse
events, reward and punish, two named concepts, a regenerated path and the arm; a screenshot is saved.

Set CIMODEL_SCREENSHOT=path.png to keep the screenshot (the README's picture is made that way)."""

from __future__ import annotations

import os
import re
import shutil
import socket
import threading
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("fastapi", reason="the [app] extra (fastapi) is not installed")
uvicorn = pytest.importorskip("uvicorn", reason="the [app] extra (uvicorn) is not installed")
sync_api = pytest.importorskip("playwright.sync_api", reason="playwright (dev extra) is not installed")

from cimodel.app.server import create_app  # noqa: E402
from cimodel.app.session import TeachingSession  # noqa: E402
from cimodel.experiments.signs import generate_signs  # noqa: E402

CHROMIUM = next((p for p in (shutil.which("chromium"), "/usr/bin/chromium", shutil.which("chromium-browser"))
                 if p and Path(p).exists()), None)
if CHROMIUM is None and os.environ.get("CI"):
    raise RuntimeError("CI must run the browser test: .ci/run installs Debian's chromium")
pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="no Chromium browser here (apt-get install chromium)")
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync"]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture()
def served(tmp_path):
    """The app with a memory file, served by uvicorn in a thread on a free local port."""
    session = TeachingSession("visual", memory=tmp_path / "memory.pt")
    port = free_port()
    server = uvicorn.Server(uvicorn.Config(create_app(session), host="127.0.0.1", port=port, log_level="warning"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 20
    while not server.started:
        if time.monotonic() > deadline or not thread.is_alive():
            raise RuntimeError("the app did not start")
        time.sleep(0.05)
    yield f"http://127.0.0.1:{port}/", session
    server.should_exit = True
    thread.join(timeout=10)


def draw(page, trajectory: np.ndarray, pause_ms: int = 10) -> None:
    """Draw an image-pixel trajectory on the canvas with real mouse events."""
    box = page.locator("#canvas").bounding_box()
    sx, sy = box["width"] / 640.0, box["height"] / 480.0
    pts = [(box["x"] + u * sx, box["y"] + v * sy) for u, v in trajectory]
    page.mouse.move(*pts[0])
    page.mouse.down()
    for p in pts[1:]:
        page.mouse.move(*p)
        page.wait_for_timeout(pause_ms)
    page.mouse.up()


def test_teaching_two_concepts_in_a_real_browser(served, tmp_path):
    url, session = served
    hearts = [d.trajectory for d in generate_signs({("Heart", "1"): 2}, seed=4)]
    ticks = [d.trajectory for d in generate_signs({("Tick", "1"): 1}, seed=5)]
    errors: list[str] = []
    with sync_api.sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=FLAGS)
        try:
            page = browser.new_page(viewport={"width": 1360, "height": 1020})
            page.on("pageerror", lambda exc: errors.append(str(exc)))
            page.on("console", lambda msg: errors.append(msg.text) if msg.type == "error" else None)
            page.goto(url)
            page.wait_for_function("document.getElementById('mode').textContent.length > 0")  # state loaded
            expect = sync_api.expect

            # 1: a heart into an empty memory founds a concept; the person names it
            draw(page, hearts[0])
            expect(page.locator("#performs")).to_have_text("New concept")
            page.fill("#name-input", "heart")
            page.click("#name-form button")
            expect(page.locator("#concepts li .title")).to_have_text(["“heart”"])

            # 2: another heart: the robot performs "heart" (path + arm); reward
            draw(page, hearts[1])
            expect(page.locator("#performs")).to_have_text("I perform: “heart”")
            assert len(page.get_attribute("#regen-path", "points").split()) >= 10
            expect(page.locator("#arm-front line")).not_to_have_count(0)
            page.click("#reward")
            expect(page.locator("#performs")).to_have_text("Learned: “heart”")

            # 3: a tick: the robot tries "heart"; punish -> a new concept, named "tick"
            draw(page, ticks[0])
            expect(page.locator("#performs")).to_have_text("I perform: “heart”")
            page.click("#punish")
            expect(page.locator("#performs")).to_have_text("New concept")
            page.fill("#name-input", "tick")
            page.click("#name-form button")
            expect(page.locator("#concepts li .title")).to_have_text(["“heart”", "“tick”"])
            expect(page.locator("#history tbody tr")).to_have_count(3)

            # recognise only: the first heart drawn again is recognised (as one of the two: the stroke's timing
            # follows the machine's load, so the exact sequence varies) and regenerated; the memory stays as it is
            page.check("#recognise-only")
            draw(page, hearts[0])
            expect(page.locator("#performs")).to_have_text(re.compile("Recognised: “(heart|tick)”"))
            expect(page.locator("#history tbody tr")).to_have_count(3)
            points = page.get_attribute("#regen-path", "points").split()
            assert len(points) >= 10
            page.wait_for_timeout(2500)  # let the arm finish drawing
            shot = tmp_path / "teach.png"
            page.screenshot(path=str(shot), full_page=True)
        finally:
            browser.close()
    assert shot.stat().st_size > 10_000 and shot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    if os.environ.get("CIMODEL_SCREENSHOT"):
        shutil.copyfile(shot, os.environ["CIMODEL_SCREENSHOT"])
    assert errors == []
    learner = session.learners["visual"]
    assert len(learner.history) == 3 and sorted(learner.memory.concepts) == [0, 1]
    assert [learner.memory.concepts[c].label for c in (0, 1)] == ["heart", "tick"]
    assert [r.created_concept for r in learner.history] == [True, False, True]
    assert (tmp_path / "memory.pt").exists()  # autosaved
