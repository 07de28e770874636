"""``volt3d app``: its checks without a browser, then the page end to end in headless Chromium.

The browser test starts ``volt3d app`` in a subprocess on localhost (HOME, TMPDIR and the working
directory pointed at empty folders, to check that it writes only to its own temp directory),
uploads images, presses Reconstruct, waits for the 3D view and saves a screenshot to
``artifacts/app-screenshot.png`` (and to ``$VOLT3D_APP_SCREENSHOT`` when that is set, e.g. to
refresh ``docs/img/app-screenshot.png`` with the demo's checkpoint).
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from volt3d.checkpoint import save_checkpoint
from volt3d.models import create_model

REPO = Path(__file__).resolve().parents[1]
CHROMIUM, CHROMEDRIVER = Path("/usr/bin/chromium"), Path("/usr/bin/chromedriver")
CHROME_FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                "--disable-component-update", "--disable-sync", "--no-first-run", "--window-size=1400,1250")


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory) -> Path:
    """An untrained small VolT whose occupancy prior of 0.3 puts about half the voxels above 0.3."""
    torch.manual_seed(0)
    model = create_model("volt", "small", input_size=64, occupancy_prior=0.3)
    return save_checkpoint(tmp_path_factory.mktemp("ckpt") / "best", model, {"threshold": 0.3})


@pytest.fixture(scope="module")
def uploads(tmp_path_factory, sample_root) -> dict[str, Path]:
    folder = tmp_path_factory.mktemp("uploads")
    renders = sorted((sample_root / "ShapeNetRendering").glob("03001627/*/rendering/0[0-2].png"))
    files = {f"view{i}.png": p for i, p in enumerate(renders)}
    out = {name: Path(shutil.copy(p, folder / name)) for name, p in files.items()}
    rgba = np.asarray(Image.open(renders[0])).astype(np.float32)
    a = rgba[..., 3:] / 255.0
    photo = (rgba[..., :3] * a + 250 * (1 - a)).astype(np.uint8)  # the chair "photographed" on white
    Image.fromarray(photo).resize((411, 411), Image.LANCZOS).save(folder / "photo.jpg", quality=90)
    out["photo.jpg"] = folder / "photo.jpg"
    (folder / "notes.png").write_text("not a picture\n")
    out["notes.png"] = folder / "notes.png"
    return out


# ---- the backend, no browser ----------------------------------------------------------------------

def test_backend_limits_and_outputs(checkpoint, uploads, tmp_path):
    from volt3d.app import AppBackend, AppLimits

    backend = AppBackend(checkpoint, workdir=tmp_path, limits=AppLimits(max_images=3, max_bytes=10**6))
    with pytest.raises(ValueError, match="Upload 1 to 3 images"):
        backend.reconstruct([])
    with pytest.raises(ValueError, match="4 images uploaded; the limit is 3"):
        backend.reconstruct([str(uploads["view0.png"])] * 4)
    with pytest.raises(ValueError, match=r"^notes.png: not an image"):  # the user's name, not the server path
        backend.reconstruct([str(uploads["notes.png"])])
    with pytest.raises(ValueError, match="readme.txt: not an image"):
        backend.check_files(["/somewhere/readme.txt"])
    small = AppBackend(checkpoint, workdir=tmp_path, limits=AppLimits(max_bytes=1000))
    with pytest.raises(ValueError, match=r"^view0.png: file is .* the limit is"):
        small.reconstruct([str(uploads["view0.png"])])
    few = AppBackend(checkpoint, workdir=tmp_path, limits=AppLimits(max_pixels=10_000))
    with pytest.raises(ValueError, match=r"^view0.png: 137×137 = 0.0 MP, the limit is 0 MP"):
        few.reconstruct([str(uploads["view0.png"])])
    grid, seen, notes = backend.reconstruct([str(uploads["view0.png"]), str(uploads["photo.jpg"])])
    assert grid.shape == (32, 32, 32) and len(seen) == 2 and seen[0].shape == (64, 64, 3)
    assert "alpha channel" in notes[0] and "estimated" in notes[1]
    paths = backend.export(grid, 0.3)
    assert [p.suffix for p in paths] == [".glb", ".obj", ".binvox"]
    assert all(p.is_file() and tmp_path in p.parents for p in paths)


def test_example_objects(sample_root, tmp_path):
    from volt3d.app import example_objects

    examples = example_objects(sample_root, split="test") | example_objects(sample_root, split="train")
    assert examples and all(len(v) == 24 for v in examples.values())
    with pytest.raises(FileNotFoundError, match="no ShapeNet.json"):
        example_objects(tmp_path)


# ---- the page in headless Chromium ----------------------------------------------------------------

def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_http(url: str, proc: subprocess.Popen, timeout: float = 90.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise AssertionError(f"volt3d app exited with {proc.returncode}:\n{proc.stdout.read()}")
        try:
            with urllib.request.urlopen(url, timeout=2) as r:
                if r.status == 200:
                    return
        except OSError:
            time.sleep(0.5)
    raise AssertionError(f"volt3d app did not answer on {url} within {timeout:.0f} s")


def _files_under(folder: Path) -> list[Path]:
    return [p for p in folder.rglob("*") if p.is_file()]


@pytest.mark.browser
@pytest.mark.slow
def test_app_in_browser(checkpoint, uploads, sample_root, tmp_path, monkeypatch):
    if not (CHROMIUM.exists() and CHROMEDRIVER.exists()):
        pytest.skip(f"needs {CHROMIUM} and {CHROMEDRIVER} (Debian packages chromium, chromium-driver)")
    from selenium import webdriver
    from selenium.common.exceptions import TimeoutException
    from selenium.webdriver.common.by import By
    from selenium.webdriver.common.keys import Keys
    from selenium.webdriver.support import expected_conditions as ec
    from selenium.webdriver.support.ui import WebDriverWait

    home, tmp, cwd = (tmp_path / d for d in ("home", "tmp", "cwd"))
    for d in (home, tmp, cwd):
        d.mkdir()
    port = _free_port()
    env = {**os.environ, "HOME": str(home), "TMPDIR": str(tmp), "PYTHONUNBUFFERED": "1"}
    # A trained checkpoint (e.g. make demo's) gives a screenshot worth showing in the README.
    served = os.environ.get("VOLT3D_APP_CHECKPOINT", str(checkpoint))
    cmd = [sys.executable, "-m", "volt3d.cli", "app", "--checkpoint", served, "--port", str(port),
           "--data", str(sample_root)]
    proc = subprocess.Popen(cmd, cwd=cwd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)
    driver = None
    try:
        _wait_http(f"http://127.0.0.1:{port}/", proc)
        opts = webdriver.ChromeOptions()
        opts.binary_location = str(CHROMIUM)
        for flag in (*CHROME_FLAGS, f"--user-data-dir={tmp_path / 'chrome-profile'}"):
            opts.add_argument(flag)
        monkeypatch.setenv("SE_OFFLINE", "true")  # Selenium Manager must not look for drivers online
        driver = webdriver.Chrome(options=opts, service=webdriver.ChromeService(str(CHROMEDRIVER)))
        driver.get(f"http://127.0.0.1:{port}/")
        wait = WebDriverWait(driver, 90)
        file_input = (By.CSS_SELECTOR, "#volt3d-images input[type=file]")
        names = ["view0.png", "view1.png", "view2.png", "photo.jpg"]
        paths = "\n".join(str(uploads[n]) for n in names)  # one send_keys, several files
        wait.until(ec.presence_of_element_located(file_input)).send_keys(paths)
        wait.until(lambda d: len(d.find_elements(By.CSS_SELECTOR, "#volt3d-images tbody tr")) == len(names))
        driver.find_element(By.CSS_SELECTOR, "#volt3d-run").click()
        wait.until(ec.text_to_be_present_in_element((By.ID, "volt3d-status"), "Reconstructed from 4 view(s)"))
        wait.until(ec.presence_of_element_located((By.CSS_SELECTOR, "#volt3d-viewer canvas")))
        wait.until(lambda d: len(d.find_elements(By.CSS_SELECTOR, "#volt3d-downloads tbody tr")) == 3)
        downloads = driver.find_element(By.ID, "volt3d-downloads").text.replace("\n", "")
        assert all(f"reconstruction{ext}" in downloads for ext in (".glb", ".obj", ".binvox")), downloads
        assert len(driver.find_elements(By.CSS_SELECTOR, "#volt3d-seen img")) >= 4
        status = driver.find_element(By.ID, "volt3d-status").text
        assert "mask estimated from the background" in status and "alpha channel" in status
        canvas = driver.find_element(By.CSS_SELECTOR, "#volt3d-viewer canvas")
        assert canvas.size["width"] > 200 and canvas.size["height"] > 200
        shot = REPO / "artifacts" / "app-screenshot.png"
        shot.parent.mkdir(exist_ok=True)

        def drawn_spread(d) -> float:
            """Grey-level spread inside the viewer's canvas on a fresh screenshot (0: background only)."""
            d.save_screenshot(str(shot))
            view = np.asarray(Image.open(shot).convert("RGB"))
            x0, y0 = canvas.location["x"], canvas.location["y"]
            return float(view[y0 + 10 : y0 + canvas.size["height"] - 10,
                              x0 + 10 : x0 + canvas.size["width"] - 10].std())

        # The viewer loads the mesh and draws it in software GL: on a loaded machine that takes a while,
        # so poll for the drawing (a fixed 3 s sleep failed once at load 8) instead of sleeping.
        try:
            WebDriverWait(driver, 60, poll_frequency=1).until(lambda d: drawn_spread(d) > 10)
        except TimeoutException:
            pytest.fail(f"the 3D viewer drew nothing but its background (spread {drawn_spread(driver):.1f})")
        if os.environ.get("VOLT3D_APP_SCREENSHOT"):  # refresh the README's picture on request only
            shutil.copy(shot, os.environ["VOLT3D_APP_SCREENSHOT"])

        number = driver.find_element(By.CSS_SELECTOR, "#volt3d-threshold input[type=number]")
        number.clear()
        number.send_keys("0.5", Keys.ENTER)
        wait.until(ec.text_to_be_present_in_element((By.ID, "volt3d-status"), "Re-meshed at threshold 0.5"))

        driver.find_element(By.ID, "volt3d-use-example").click()  # the first object of --data, 3 views
        wait.until(lambda d: len(d.find_elements(By.CSS_SELECTOR, "#volt3d-images tbody tr")) == 3)
        driver.find_element(By.ID, "volt3d-run").click()
        wait.until(ec.text_to_be_present_in_element((By.ID, "volt3d-status"), "Reconstructed from 3 view(s)"))

        driver.find_element(By.CSS_SELECTOR, "#volt3d-images button[aria-label='Clear']").click()
        wait.until(ec.presence_of_element_located(file_input)).send_keys(str(uploads["notes.png"]))
        wait.until(lambda d: len(d.find_elements(By.CSS_SELECTOR, "#volt3d-images tbody tr")) == 1)
        driver.find_element(By.CSS_SELECTOR, "#volt3d-run").click()
        wait.until(lambda d: "notes.png: not an image" in d.find_element(By.TAG_NAME, "body").text)
    finally:
        if driver is not None:
            driver.quit()
        proc.send_signal(signal.SIGINT)  # as Ctrl-C: the app removes its temp directory
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
    assert _files_under(cwd) == [] and _files_under(home) == [], "the app wrote outside its temp directory"
    leftovers = [p for p in tmp.iterdir() if not p.name.startswith("volt3d-app-")]
    assert leftovers == [], f"the app wrote {leftovers} outside its own temp directory"
