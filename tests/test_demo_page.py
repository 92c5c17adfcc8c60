"""The browser demo page (service/demo.py, service/static/).

In-process: the routes, their headers, the off switch and the contract (the page is not in it). In a real
browser: headless Chromium with its driver from the Debian packages, driven by Selenium, against a real
`tinypose serve` of the bundled model on 127.0.0.1 with an API key. The page must show the service's 401
and 422, take the key, draw the sample frame's answer (one click, the file picker, a drop) where the answer
says (checked on a screenshot of the canvas) with the table equal to the service's own answer, and run live
mode on Chromium's fake camera fed from a .y4m file made from the sample frame. Set
TINYPOSE_DEMO_SCREENSHOT=PATH to keep the page's screenshot (the README's docs/images/demo_page.png is made
so).
"""

from __future__ import annotations

import json
import os
import shutil
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from fastapi.testclient import TestClient

from service.app import create_app
from service.settings import ServiceSettings
from tests.service_exported_engine import REPO, running_server

BUNDLED = REPO / "model" / "weights" / "tinydetr_pose_synth_ycbv.onnx"
SAMPLE = REPO / "examples" / "sample_frame.jpg"
SAMPLE_K = REPO / "examples" / "sample_frame.json"
CHROMIUM = Path("/usr/bin/chromium")
CHROMEDRIVER = Path("/usr/bin/chromedriver")
API_KEY = "demo-page-key"
# Corner i of a model box takes the max x if i & 4, the max y if i & 2, the max z if i & 1 (as the page).
BOX_EDGES = ((0, 1), (1, 3), (3, 2), (2, 0), (4, 5), (5, 7), (7, 6), (6, 4), (0, 4), (1, 5), (2, 6), (3, 7))
CHROMIUM_FLAGS = (
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
    "--window-size=1360,960", "--use-fake-device-for-media-stream", "--use-fake-ui-for-media-stream",
)  # fmt: skip
# Overlay colours of service/static/demo.js, as loose BGR tests on the screenshot.
CENTRE_RULE = ((200, 0, 200), (255, 80, 255))  # magenta #ff00ff
BOX_RULE = ((0, 170, 210), (110, 255, 255))  # yellow #ffd400

# What a drag and drop hands the page: a drop event carrying the sample frame as a file.
DROP_SAMPLE = """
const done = arguments[arguments.length - 1];
fetch("demo/sample.jpg").then((response) => response.blob()).then((blob) => {
  const data = new DataTransfer();
  data.items.add(new File([blob], "dropped.jpg", { type: "image/jpeg" }));
  document.body.dataset.status = "dropping";
  const drop = new DragEvent("drop", { dataTransfer: data, bubbles: true, cancelable: true });
  document.getElementById("stage").dispatchEvent(drop);
  done();
});
"""
needs_browser = pytest.mark.skipif(
    not (CHROMIUM.is_file() and CHROMEDRIVER.is_file()),
    reason="needs headless Chromium: apt-get install chromium chromium-driver",
)


def _sample_intrinsics() -> dict[str, float]:
    K = json.loads(SAMPLE_K.read_text())["K"]
    return {"fx": K[0][0], "fy": K[1][1], "cx": K[0][2], "cy": K[1][2]}


# ----------------------------------------------------------------------------------------------------------
# In-process: routes and settings


def test_demo_routes_serve_the_page_its_files_and_the_sample_outside_the_contract() -> None:
    app = create_app(ServiceSettings(model_path=None))
    client = TestClient(app)  # no lifespan: the page needs no engine
    page = client.get("/")
    assert page.status_code == 200 and page.headers["content-type"].startswith("text/html")
    assert "default-src 'none'" in page.headers["content-security-policy"]
    assert 'src="demo/demo.js"' in page.text and "http" not in page.text.replace("X-API-Key", "")
    script = client.get("/demo/demo.js")
    assert script.status_code == 200 and script.headers["content-type"].startswith("text/javascript")
    assert client.get("/demo/demo.css").headers["content-type"].startswith("text/css")
    for missing in ("/demo/index.html", "/demo/..%2Fdemo.py", "/demo/nothing.js"):
        answer = client.get(missing)
        assert answer.status_code == 404 and answer.json()["error"], missing
    sample = client.get("/demo/sample.json").json()
    assert {name: sample[name] for name in ("fx", "fy", "cx", "cy")} == _sample_intrinsics()
    image = client.get("/demo/sample.jpg")
    assert image.headers["content-type"] == "image/jpeg" and image.content == SAMPLE.read_bytes()
    spec_paths = set(app.openapi()["paths"])
    assert not any(path == "/" or path.startswith("/demo") for path in spec_paths)


def test_demo_page_off_switch_from_the_environment_and_the_flag(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("TINYPOSE_DEMO_PAGE", "false")
    off = TestClient(create_app(ServiceSettings(model_path=None)))
    for path in ("/", "/demo/demo.js", "/demo/sample.jpg"):
        assert off.get(path).status_code == 404, path
    monkeypatch.delenv("TINYPOSE_DEMO_PAGE")
    import argparse

    from service.cli import _settings_from_args, register

    parser = argparse.ArgumentParser()
    register(parser.add_subparsers(dest="command"))
    assert _settings_from_args(parser.parse_args(["serve", "--no-demo-page"])).demo_page is False
    assert _settings_from_args(parser.parse_args(["serve"])).demo_page is True


# ----------------------------------------------------------------------------------------------------------
# In Chromium


def write_y4m(path: Path, image_bgr: np.ndarray, frames: int = 4, fps: int = 10) -> Path:
    """A short uncompressed video (YUV4MPEG2, 4:2:0) of one still frame, for Chromium's fake camera."""
    height, width = image_bgr.shape[:2]
    planes = cv2.cvtColor(image_bgr, cv2.COLOR_BGR2YUV_I420).tobytes()  # Y, then U, then V
    with path.open("wb") as out:
        out.write(f"YUV4MPEG2 W{width} H{height} F{fps}:1 Ip A1:1 C420jpeg\n".encode("ascii"))
        for _ in range(frames):
            out.write(b"FRAME\n" + planes)
    return path


@pytest.fixture(scope="module")
def server() -> str:
    with running_server(BUNDLED, "--api-key", API_KEY, "--no-intra-op-spin") as url:
        yield url


@pytest.fixture(scope="module")
def browser(tmp_path_factory: pytest.TempPathFactory):
    webdriver = pytest.importorskip("selenium.webdriver", reason="needs selenium (the dev extra)")
    from selenium.webdriver.chrome.service import Service

    folder = tmp_path_factory.mktemp("chromium")
    video = write_y4m(folder / "camera.y4m", cv2.imread(str(SAMPLE)))
    options = webdriver.ChromeOptions()
    options.binary_location = str(CHROMIUM)
    for flag in CHROMIUM_FLAGS:
        options.add_argument(flag)
    options.add_argument(f"--use-file-for-fake-video-capture={video}")
    options.add_argument(f"--user-data-dir={folder / 'profile'}")
    os.environ.setdefault("SE_AVOID_STATS", "true")  # the driver is given: Selenium Manager never runs
    driver = webdriver.Chrome(service=Service(str(CHROMEDRIVER)), options=options)
    driver.set_script_timeout(30)
    try:
        yield driver
    finally:
        driver.quit()


def _wait(driver, condition, timeout_s: float = 30, what: str = "the page") -> object:  # noqa: ANN001
    from selenium.webdriver.support.ui import WebDriverWait

    return WebDriverWait(driver, timeout_s, poll_frequency=0.05).until(condition, f"waiting for {what}")


def _status(driver) -> str:  # noqa: ANN001 - a WebDriver
    return driver.find_element("tag name", "body").get_attribute("data-status")


def _open_page(driver, server: str) -> None:  # noqa: ANN001 - a WebDriver
    driver.get(server + "/")
    _wait(driver, lambda d: _status(d) not in ("loading", None), what="the page to start")


def _set_field(driver, element_id: str, text: str) -> None:  # noqa: ANN001 - a WebDriver
    from selenium.webdriver.common.keys import Keys

    element = driver.find_element("id", element_id)
    element.clear()
    element.send_keys(text, Keys.TAB)  # TAB: the change event


def _error_text(driver) -> str:  # noqa: ANN001 - a WebDriver
    element = driver.find_element("id", "error")
    return element.text if element.is_displayed() else ""


def _upload(driver, path: Path) -> None:  # noqa: ANN001 - a WebDriver
    driver.execute_script("document.body.dataset.status = 'uploading'")
    driver.find_element("id", "file-input").send_keys(str(path))
    _wait(driver, lambda d: _status(d) in ("drawn", "error"), what="the answer")


def _set_threshold(driver, value: float) -> None:  # noqa: ANN001 - a WebDriver
    driver.execute_script(
        "const s = document.getElementById('score'); s.value = arguments[0];"
        "s.dispatchEvent(new Event('input'));",
        str(value),
    )


def _pose_table(driver) -> list[list[str]]:  # noqa: ANN001 - a WebDriver
    return driver.execute_script(
        "return [...document.querySelectorAll('#poses tbody tr')].map("
        "row => [...row.cells].map(cell => cell.textContent));"
    )


def _canvas_png(driver) -> np.ndarray:  # noqa: ANN001 - a WebDriver
    png = driver.find_element("id", "canvas").screenshot_as_png
    return cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)


def _pixels_in(image: np.ndarray, rule: tuple, centre: np.ndarray, radius: int) -> int:
    x, y = (int(round(value)) for value in centre)
    window = image[max(0, y - radius) : y + radius + 1, max(0, x - radius) : x + radius + 1]
    low, high = (np.array(bound) for bound in rule)
    return int(np.all((window >= low) & (window <= high), axis=-1).sum())


def _projected_corners(detection: dict, box: dict, K: dict) -> np.ndarray:
    bits = np.array([[(i >> 2) & 1, (i >> 1) & 1, i & 1] for i in range(8)], dtype=np.float64)
    corners = np.asarray(box["box_min_m"]) + bits * np.asarray(box["box_size_m"])
    camera = corners @ np.asarray(detection["rotation"]).T + np.asarray(detection["translation_m"])
    u = K["fx"] * camera[:, 0] / camera[:, 2] + K["cx"]
    v = K["fy"] * camera[:, 1] / camera[:, 2] + K["cy"]
    return np.stack([u, v], axis=1)


@needs_browser
def test_page_shows_the_services_errors_and_works_with_the_api_key(browser, server: str) -> None:  # noqa: ANN001
    _open_page(browser, server)
    _set_field(browser, "api-key", "")  # forget a key that the tab kept from an earlier test
    # Without the key the page says what the service said: /v1/model's 401 naming X-API-Key.
    _wait(browser, lambda d: "401" in _error_text(d), what="the 401")
    assert "X-API-Key" in _error_text(browser)
    _set_field(browser, "api-key", API_KEY)
    _wait(browser, lambda d: "tinydetr" in d.find_element("id", "model-line").text, what="the model line")
    assert _error_text(browser) == ""
    # A bad intrinsic is the service's 422, shown with its field.
    _set_field(browser, "fx", "-5")
    _upload(browser, SAMPLE)
    text = _error_text(browser)
    assert _status(browser) == "error" and "422" in text and "fx" in text, text


@needs_browser
def test_sample_frame_drawn_where_the_answer_says(browser, server: str, tmp_path: Path) -> None:  # noqa: ANN001
    from service.client import TinyPoseClient

    _open_page(browser, server)
    _set_field(browser, "api-key", API_KEY)
    _wait(browser, lambda d: d.find_element("id", "sample-button").is_displayed(), what="the sample button")
    K = _sample_intrinsics()
    with TinyPoseClient(server, api_key=API_KEY) as client:
        model = client.model_info().model_dump()
        expected = client.predict(SAMPLE.read_bytes(), tuple(K.values()), score_threshold=0.0)
    detections = [detection.model_dump() for detection in expected.detections]
    assert detections, "the bundled model finds nothing on the sample frame"
    # The score slider: keep the (up to) four best, so that the overlay is readable and every box is checked.
    threshold = np.floor(detections[min(3, len(detections) - 1)]["score"] * 100) / 100
    shown = [d for d in detections if d["score"] >= threshold]

    # One click: the sample frame with its own camera.
    browser.execute_script("document.body.dataset.status = 'clicked'")
    browser.find_element("id", "sample-button").click()
    _wait(browser, lambda d: _status(d) in ("drawn", "error"), what="the sample's answer")
    assert _status(browser) == "drawn", _error_text(browser)
    assert browser.find_element("id", "preset").get_attribute("value") == "sample"
    _set_threshold(browser, threshold)
    clicked = _pose_table(browser)

    # The file picker: the same frame, the same answer.
    started = time.monotonic()
    _upload(browser, SAMPLE)
    upload_s = time.monotonic() - started
    assert _status(browser) == "drawn", _error_text(browser)
    table = _pose_table(browser)
    assert table == clicked and len(table) == len(shown)
    for row, detection in zip(table, shown, strict=True):
        assert row[1].startswith(detection["label"])
        assert abs(float(row[2]) - detection["score"]) <= 5e-4
        numbers = [float(cell) for cell in row[3:10]]
        assert np.allclose(numbers, [*detection["translation_m"], *detection["quaternion_xyzw"]], atol=6e-5)
    # A file dropped on the frame: the same answer again.
    browser.execute_async_script(DROP_SAMPLE)
    _wait(browser, lambda d: _status(d) in ("drawn", "error"), what="the dropped frame's answer")
    assert _pose_table(browser) == table
    timings = browser.find_element("id", "timings").text
    assert "inference" in timings and "round trip" in timings
    assert f"{len(shown)} of {len(detections)} detections shown" in browser.find_element("id", "status").text

    # The screenshot: not blank, and the overlay where the answer puts each object.
    drawn = _canvas_png(browser)
    frame = cv2.imread(str(SAMPLE))
    scale = drawn.shape[1] / frame.shape[1]
    assert drawn.shape[0] == round(frame.shape[0] * scale) and drawn.std() > 20
    plain = cv2.resize(frame, (drawn.shape[1], drawn.shape[0]))
    assert np.abs(drawn.astype(int) - plain.astype(int)).mean() > 1.0
    radius = max(3, round(4 * scale))
    for detection in shown:
        centre = np.asarray(detection["center_px"]) * scale
        assert _pixels_in(drawn, CENTRE_RULE, centre, radius) >= 4, detection["label"]
        assert _pixels_in(plain, CENTRE_RULE, centre, radius) == 0
    # The 3D boxes: points along each projected model-box edge (labels may hide a few), against the frame.
    boxes = {entry["class_id"]: entry for entry in model["objects"] if entry.get("box_size_m")}
    points = [
        (1 - f) * corners[a] + f * corners[b]
        for detection in shown
        if detection["class_id"] in boxes
        for corners in [_projected_corners(detection, boxes[detection["class_id"]], K)]
        for a, b in BOX_EDGES
        for f in np.linspace(0, 1, 6)
    ]
    inside = [p * scale for p in points if 4 <= p[0] < frame.shape[1] - 4 and 4 <= p[1] < frame.shape[0] - 4]
    on_box = np.mean([_pixels_in(drawn, BOX_RULE, point, 2) > 0 for point in inside]) if inside else 1.0
    in_frame = np.mean([_pixels_in(plain, BOX_RULE, point, 2) > 0 for point in inside]) if inside else 0.0
    assert on_box >= 0.7 and in_frame <= 0.3, (on_box, in_frame, len(inside))

    screenshot = tmp_path / "demo_page.png"
    browser.save_screenshot(str(screenshot))
    if os.environ.get("TINYPOSE_DEMO_SCREENSHOT"):
        shutil.copyfile(screenshot, os.environ["TINYPOSE_DEMO_SCREENSHOT"])
    print(
        f"upload to drawn answer: {upload_s * 1e3:.0f} ms; box edge points {len(inside)}: "
        f"{on_box:.0%} drawn, {in_frame:.0%} in the plain frame"
    )


@needs_browser
def test_live_mode_round_trips_frames_from_the_fake_camera(browser, server: str, tmp_path: Path) -> None:  # noqa: ANN001
    from selenium.webdriver.support.ui import Select

    _open_page(browser, server)
    _set_field(browser, "api-key", API_KEY)
    _wait(browser, lambda d: "tinydetr" in d.find_element("id", "model-line").text, what="the model line")
    _wait(browser, lambda d: d.find_element("id", "sample-button").is_displayed(), what="the sample camera")
    Select(browser.find_element("id", "preset")).select_by_value("sample")  # the fake camera shows that frame
    browser.find_element("id", "live-button").click()
    _wait(browser, lambda d: int(d.find_element("tag name", "body").get_attribute("data-frames")) >= 4,
          timeout_s=40, what="four live frames")  # fmt: skip
    status = browser.find_element("id", "status").text
    assert status.startswith("live: ") and " fps" in status and "640×480" in status, status
    fps = float(status.split(" frames, ")[1].split(" fps")[0])
    assert fps > 0
    assert _error_text(browser) == ""
    live_canvas = _canvas_png(browser)
    cv2.imwrite(str(tmp_path / "live_canvas.png"), live_canvas)
    assert live_canvas.std() > 20
    browser.find_element("id", "live-button").click()
    _wait(browser, lambda d: _status(d) == "stopped", what="live mode to stop")
    frames = int(browser.find_element("tag name", "body").get_attribute("data-frames"))
    print(f"live mode: {frames} frames, {fps:.1f} fps")
