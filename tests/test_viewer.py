"""``egopose view``: the viser viewer tested for real in headless Chromium — the page loads, draws the humanoid, and
the timeline moves it. Chromium comes from Debian's ``chromium`` package (scripts/setup.sh installs it)."""

from __future__ import annotations

import os
import time

import numpy as np
import pytest

from chromium import Browser, chromium_binary
from egopose.cli import main

if not os.environ.get("CI"):  # CI installs the test extra, viser included: there a missing viser fails
    pytest.importorskip("viser")


@pytest.fixture(scope="module")
def browser(tmp_path_factory):
    if chromium_binary() is None:
        if os.environ.get("CI"):
            pytest.fail("CI needs Chromium (scripts/setup.sh installs Debian's chromium)")
        pytest.skip("no chromium installed")
    b = Browser(tmp_path_factory.mktemp("chromium-profile"), size=(800, 600))
    yield b
    b.close()


def walking_qpos(humanoid, T=60):
    """The humanoid's rest pose walking 1.5 m along +x, swinging its hinges. (T, nq)"""
    q = np.tile(humanoid.model.qpos0, (T, 1))
    q[:, 0] = np.linspace(-0.75, 0.75, T)
    q[:, 2] = 1.0
    q[:, 7:] = 0.3 * np.sin(np.linspace(0, 2 * np.pi, T))[:, None]
    return q


#: the scene's part of an 800 x 600 screenshot: below viser's notices (an orange-edged "software WebGL" card at the
#: top left) and left of the control panel
SCENE = (slice(160, 600), slice(0, 460))


def body_mask(img: np.ndarray) -> np.ndarray:
    """Pixels of the estimate's orange (ESTIMATE_RGB under three.js lighting) in :data:`SCENE`."""
    r, g, b = (img[SCENE][..., i].astype(int) for i in range(3))
    return (r > 120) & (r - b > 80) & (g > 30) & (g < r - 30)


def wait_for_body(browser, min_pixels=150, timeout=20.0):
    t0 = time.time()
    while time.time() - t0 < timeout:
        img = browser.screenshot()
        if body_mask(img).sum() >= min_pixels:  # left of the control panel
            return img
        time.sleep(0.3)
    raise AssertionError(f"no humanoid on the page after {timeout} s")


def test_page_loads_draws_the_humanoid_and_the_timeline_moves_it(browser, humanoid, tmp_path):
    from egopose.viz.viewer import Viewer

    v = Viewer(humanoid, port=0)
    try:
        q = walking_qpos(humanoid)
        v.load(q, truth=q[::-1], forecasts=[(10, q[11:40])])
        v.show_truth.value = False  # its translucent blue over the orange would change the body's colour
        browser.goto(v.url)
        img0 = wait_for_body(browser)
        assert browser.evaluate("document.querySelectorAll('canvas').length") >= 1
        m0 = body_mask(img0)
        bg = img0[SCENE][~m0]
        assert (bg.astype(int).sum(-1) > 600).mean() > 0.5  # the background is light; the body is not background
        v.slider.value = len(q) - 1   # the timeline (what dragging the slider does)
        t0 = time.time()
        while time.time() - t0 < 10:
            m1 = body_mask(browser.screenshot())
            if m1.sum() > 150 and abs(np.argwhere(m1)[:, 1].mean() - np.argwhere(m0)[:, 1].mean()) > 30:
                break
            time.sleep(0.3)
        x0, x1 = np.argwhere(m0)[:, 1].mean(), np.argwhere(m1)[:, 1].mean()
        assert x1 - x0 > 30, (x0, x1)  # walked along +x: to the right on the screen (camera at -y looking +y)
        assert v.frame == len(q) - 1 and not v.truth.visible and not v.forecast.visible
        v.show_truth.value = True
        assert v.truth.visible
        v.slider.value = 20   # a forecast issued at frame 10 is drawn 9 steps in
        assert v.forecast.visible
    finally:
        v.close()


def test_view_command_serves_a_result_and_refuses_bad_ones(tmp_path, humanoid, capsys):
    from egopose.io import write_npz

    good = tmp_path / "r.npz"
    write_npz(good, qpos=walking_qpos(humanoid, 10))
    assert main(["view", str(good), "--port", "0", "--seconds", "0.3"]) == 0
    assert "viewer of" in capsys.readouterr().out
    bad = tmp_path / "bad.npz"
    write_npz(bad, values=np.zeros(3))
    assert main(["view", str(bad), "--port", "0", "--seconds", "0.1"]) == 2
    err = capsys.readouterr().err
    assert "bad.npz" in err and "qpos" in err and "Traceback" not in err
