"""The planning station in headless Chromium (Debian's, driven by Selenium) against a real ``targetmotion serve``.

The page's numbers are checked against ``POST /v1/plan`` for the same input; its requests are read from the
browser's own network log. Timings (first paint, replans) are printed, not asserted. Set
``TARGETMOTION_SCREENSHOT=docs/figures/station.png`` to refresh the committed screenshot.
"""

from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import requests

CHROMIUM, DRIVER = shutil.which("chromium") or "/usr/bin/chromium", shutil.which("chromedriver") or "/usr/bin/chromedriver"
if not (Path(CHROMIUM).exists() and Path(DRIVER).exists()):
    if os.environ.get("CI"):
        raise RuntimeError("the browser tests need Debian's chromium and chromium-driver: `make test` installs them")
    pytest.skip("chromium and chromedriver are not installed (make test installs them)", allow_module_level=True)

from selenium import webdriver  # noqa: E402
from selenium.webdriver.chrome.service import Service  # noqa: E402
from selenium.webdriver.common.by import By  # noqa: E402
from selenium.webdriver.common.keys import Keys  # noqa: E402
from selenium.webdriver.support.ui import WebDriverWait  # noqa: E402

PATIENT = {"PatientName": "Doe^Jane", "PatientID": "MRN-40417-XQ", "PatientBirthDate": "19610203"}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _start(host: str, log: Path, env: dict | None = None) -> tuple[subprocess.Popen, str]:
    port = _free_port()
    out = open(log, "w")
    proc = subprocess.Popen([sys.executable, "-m", "planner.cli", "serve", "--host", host, "--port", str(port),
                             "--plan-workers", "0", "--access-log", "--log-level", "info"],
                            stdout=out, stderr=subprocess.STDOUT, text=True, env=env)
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 90
    while time.monotonic() < deadline:
        try:
            if requests.get(f"{url}/", timeout=1).ok:
                return proc, url
        except requests.ConnectionError:
            if proc.poll() is not None:
                raise RuntimeError(f"server exited: {log.read_text()}")
            time.sleep(0.3)
    proc.kill()
    raise RuntimeError("server did not start within 90 s")


def _browser(tmp: Path) -> webdriver.Chrome:
    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM
    for flag in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync",
                 "--disable-dev-shm-usage", f"--user-data-dir={tmp / 'chromium'}", "--window-size=1500,1000"):
        opts.add_argument(flag)
    opts.set_capability("goog:loggingPrefs", {"performance": "ALL", "browser": "ALL"})
    return webdriver.Chrome(service=Service(DRIVER), options=opts)


def _number(text: str) -> float:
    return float(text.replace("\u2212", "-").replace("+", ""))


def _settle(driver, after: int | None = None, timeout: float = 30.0) -> int:
    """Wait until the page has shown the plan of its latest change (and of one after ``after``, if given)."""
    def done(d):
        shown = d.execute_script("return Number(document.body.dataset.planned || 0)")
        latest = d.execute_script("return state.seq")
        return shown if shown and shown == latest and (after is None or shown > after) else False
    return WebDriverWait(driver, timeout).until(done)


def _type(driver, element_id: str, value: str) -> None:
    box = driver.find_element(By.ID, element_id)
    box.send_keys(Keys.CONTROL, "a")
    box.send_keys(value)


def _requests(driver) -> list[tuple[str, str]]:
    """Every request the browser sent since the last call: (the URL, the URL of the document that sent it)."""
    sent = []
    for entry in driver.get_log("performance"):
        msg = json.loads(entry["message"])["message"]
        if msg["method"] == "Network.requestWillBeSent":
            sent.append((msg["params"]["request"]["url"], msg["params"].get("documentURL", "")))
    return sent


@pytest.fixture(scope="module")
def station(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("station")
    proc, url = _start("127.0.0.1", tmp / "server.log")
    driver = _browser(tmp)
    yield driver, url, tmp
    driver.quit()
    proc.terminate()
    proc.wait(timeout=20)


def test_the_page_plans_as_the_api_does_replans_on_a_slider_and_reads_a_strain_image(station, capsys):
    from elastography.forward import Phantom2D, simulate_strain_image

    driver, url, tmp = station
    driver.get(url + "/")
    first = _settle(driver)
    paint = driver.execute_script("return performance.getEntriesByType('paint').map(e => [e.name, e.startTime])")
    first_plan = driver.execute_script("return window.stationTimings.firstPlanMs")

    # Enter a phantom: partial support, a thinner skin, a shallower target off the needle line.
    driver.find_element(By.ID, "support").send_keys("partial")
    for field, value in (("f-skin_thickness_mm", "1.2"), ("f-target_depth_mm", "18"), ("f-offset_mm", "2"),
                         ("tolerance_mm", "2")):
        _type(driver, field, value)
    last = _settle(driver)
    space = requests.get(f"{url}/v1/space", timeout=10).json()
    params = {f["name"]: f["default"] for f in space["fields"]}
    params.update(geometry="cube", support="partial", skin_thickness_mm=1.2, target_depth_mm=18.0, offset_mm=2.0)
    plan = requests.post(f"{url}/v1/plan", json={"params": params, "indentation_mm": 6.0, "tolerance_mm": 2.0}, timeout=30).json()
    motion = _number(driver.find_element(By.ID, "motion").text)
    shift = _number(driver.find_element(By.ID, "entry-shift").text)
    assert motion == pytest.approx(plan["motion_mm"], abs=5e-4) and plan["motion_mm"] > 0.1, (motion, plan)
    assert shift == pytest.approx(plan["entry_shift_mm"], abs=5e-4) and abs(plan["entry_shift_mm"]) > 0.05, (shift, plan)
    assert driver.find_element(By.ID, "status").text == plan["status"]
    assert plan["model_version"] in driver.find_element(By.ID, "plan-model").text
    assert driver.find_elements(By.CSS_SELECTOR, "#section circle") and driver.find_elements(By.CSS_SELECTOR, "#sensitivity rect")

    # "What if": the skin modulus slider, moved by the keyboard a tenth of its range at a time.
    slider = driver.find_element(By.ID, "s-skin_modulus_mpa")
    seen = [motion]
    for _ in range(4):
        slider.send_keys(Keys.PAGE_UP)
        last = _settle(driver, after=last)
        seen.append(_number(driver.find_element(By.ID, "motion").text))
    assert len(set(seen)) == len(seen), seen  # every move replanned, every time to a new answer
    modulus = float(driver.find_element(By.ID, "f-skin_modulus_mpa").get_attribute("value"))
    assert modulus > params["skin_modulus_mpa"] * 1.5, modulus
    replans = driver.execute_script("return window.stationTimings.replans.slice(-4)")

    # A strain image from the elastography tests' forward model, uploaded through the page.
    truth = Phantom2D(skin_modulus_ratio=20.0, target_modulus_ratio=15.0, target_depth_mm=19.0, target_diameter_mm=8.0,
                      target_x_mm=1.0, skin_thickness_mm=1.5)
    image = tmp / "strain.npz"
    simulate_strain_image(truth, noise=0.02, seed=3).save(image)
    driver.find_element(By.ID, "upload").send_keys(str(image))
    WebDriverWait(driver, 180).until(lambda d: "estimated from the image" in d.find_element(By.ID, "upload-status").text
                                     or "refused" in d.find_element(By.ID, "upload-status").text)
    assert "estimated from the image" in driver.find_element(By.ID, "upload-status").text, \
        driver.find_element(By.ID, "upload-status").text
    last = _settle(driver)
    depth = float(driver.find_element(By.ID, "f-target_depth_mm").get_attribute("value"))
    offset = float(driver.find_element(By.ID, "f-offset_mm").get_attribute("value"))
    assert depth == pytest.approx(truth.target_depth_mm, abs=0.5) and offset == pytest.approx(truth.target_x_mm, abs=0.5)
    shown = driver.find_element(By.ID, "estimate-values").text
    assert "target depth" in shown and "±" in shown, shown
    assert int(driver.execute_script("return state.plan.input_samples")) > 0  # the estimate's uncertainty is sampled

    if os.environ.get("TARGETMOTION_SCREENSHOT"):  # the docs' picture: the whole page, the sensitivity chart too
        driver.set_window_size(1500, 1320)
        _settle(driver)
        driver.save_screenshot(os.environ["TARGETMOTION_SCREENSHOT"])
    shot = tmp / "station.png"
    driver.save_screenshot(str(shot))
    assert shot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

    # Out of the trained range: refused, with the reason in the user's units; out of the allowed range: invalid.
    driver.find_element(By.ID, "clear-estimate").click()
    last = _settle(driver, after=last)
    _type(driver, "f-skin_modulus_mpa", "20")
    last = _settle(driver, after=last)
    assert driver.find_element(By.ID, "status").text == "refused"
    assert "skin modulus 20 MPa is outside the trained range" in driver.find_element(By.ID, "reasons").text
    _type(driver, "f-skin_thickness_mm", "9")
    _settle(driver, after=last)
    assert driver.find_element(By.ID, "status").text == "invalid input"
    reasons = driver.find_element(By.ID, "reasons").text
    assert "skin thickness" in reasons and "9" in reasons and "5" in reasons, reasons

    # The page asked nothing of any host but the server (nor did the browser: chrome:// is its own UI, no network).
    sent = _requests(driver)
    ours = [u for u, doc in sent if doc.startswith(url)]
    assert len(ours) > 20 and all(u.startswith((url + "/", "data:", "blob:")) for u in ours), ours
    elsewhere = [u for u, _ in sent if u.split(":", 1)[0] in ("http", "https", "ws", "wss") and not u.startswith(url + "/")]
    assert not elsewhere, elsewhere
    with capsys.disabled():
        print(f"\nstation timings: paint {paint}, first plan shown {first_plan:.0f} ms after navigation; "
              f"replans on a slider move {', '.join(f'{t:.0f}' for t in replans)} ms (first view's plan #{first})")


def test_open_beyond_loopback_it_asks_for_a_token_and_a_dicom_leaves_no_patient_trace(tmp_path, capsys):
    from elastography.forward import Phantom2D, simulate_strain_image
    from test_elastography import _dicom

    home = tmp_path / "home"
    env = {k: v for k, v in os.environ.items() if k != "TARGETMOTION_TOKEN"} | {"TARGETMOTION_HOME": str(home)}
    log = tmp_path / "server.log"
    proc, url = _start("0.0.0.0", log, env)
    driver = _browser(tmp_path)
    try:
        token = (home / "server-token").read_text().strip()
        assert len(token) >= 24 and (home / "server-token").stat().st_mode & 0o077 == 0
        assert "needs the access token" in log.read_text()
        assert requests.get(f"{url}/v1/health", timeout=5).status_code == 401
        assert requests.post(f"{url}/v1/plan", json={}, headers={"Authorization": "Bearer wrong"}, timeout=5).status_code == 401
        auth = {"Authorization": f"Bearer {token}"}
        assert requests.get(f"{url}/v1/health", headers=auth, timeout=5).status_code == 200
        assert requests.get(f"{url}/", timeout=5).status_code == 200  # the page itself holds no data

        strain = simulate_strain_image(Phantom2D(skin_modulus_ratio=10.0, target_modulus_ratio=10.0), noise=0.02, seed=1).strain
        dicom = _dicom(tmp_path / "Doe_Jane.dcm", strain, spacing=(0.2, 0.2), slope=1e-5, patient=PATIENT)
        driver.get(url + "/")
        WebDriverWait(driver, 30).until(lambda d: d.find_element(By.ID, "token-dialog").get_attribute("open") is not None)
        driver.find_element(By.ID, "token").send_keys(token)
        driver.find_element(By.ID, "token-ok").click()
        _settle(driver)
        driver.find_element(By.ID, "upload").send_keys(str(dicom))
        WebDriverWait(driver, 180).until(lambda d: "estimated from the image" in d.find_element(By.ID, "upload-status").text
                                         or "refused" in d.find_element(By.ID, "upload-status").text)
        assert "estimated from the image" in driver.find_element(By.ID, "upload-status").text
        _settle(driver)
        answer = requests.post(f"{url}/v1/estimate?format=dcm", data=dicom.read_bytes(), headers=auth, timeout=180)
        assert answer.status_code == 200, answer.text
        page = driver.page_source
    finally:
        driver.quit()
        proc.terminate()
        proc.wait(timeout=20)
    traces = [v for v in PATIENT.values()] + ["Doe", "Jane", "Doe_Jane"]
    logged = log.read_text()
    assert "POST /v1/estimate" in logged  # the access log was on, and is clean
    stored = [p for p in home.rglob("*") if p.is_file()]
    for text, where in [(answer.text, "the response"), (page, "the page"), (logged, "the server's log"),
                        *[(p.read_bytes().decode("latin-1"), str(p)) for p in stored]]:
        found = [t for t in traces if t in text]
        assert not found, f"{found} in {where}"
