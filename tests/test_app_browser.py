"""``volt3d app``: its checks without a browser, then the page end to end in headless Chromium.

The browser test starts ``volt3d app`` in a subprocess on localhost (HOME, TMPDIR and the working
directory pointed at empty folders, to check that it writes only to its own temp directory),
uploads images (renders with alpha, a photo on a plain background, and a cluttered photo: a render pasted
onto stripes, a checkerboard and noise, made here), checks that each is shown beside its mask with a note
and a warning for the cluttered one, presses Reconstruct, replaces the cluttered photo's mask (uploaded,
then drawn) and checks that the model then sees another view, waits for the 3D view and saves a
screenshot to ``artifacts/app-screenshot.png`` (and to ``$VOLT3D_APP_SCREENSHOT`` when that is set, e.g.
to refresh ``docs/img/app-screenshot.png`` with the demo's checkpoint).
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from io import BytesIO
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
    photo, mask = cluttered(renders[1])
    Image.fromarray(photo).save(folder / "cluttered.jpg", quality=90)
    Image.fromarray(mask).save(folder / "cluttered-mask.png")
    out.update({name: folder / name for name in ("cluttered.jpg", "cluttered-mask.png")})
    (folder / "notes.png").write_text("not a picture\n")
    out["notes.png"] = folder / "notes.png"
    return out


def cluttered(render: Path, side: int = 411) -> tuple[np.ndarray, np.ndarray]:
    """A cluttered photo of the object of an RGBA render: the render pasted onto diagonal stripes, a
    checkerboard and noise (RGB uint8 (side, side, 3)); and its true mask (uint8 (side, side), 255 inside)."""
    rgba = np.asarray(Image.open(render).convert("RGBA").resize((side, side), Image.LANCZOS), np.float32)
    y, x = np.mgrid[0:side, 0:side].astype(np.float32)
    stripes = 128 + 90 * np.sin((x + 2 * y) / 6.0)
    checker = 70 + 120 * ((x // 29 + y // 29) % 2)
    noise = np.random.default_rng(0).normal(0, 20, (side, side, 3))
    background = np.stack([stripes, checker, 0.5 * (stripes + checker)], -1) + noise
    a = rgba[..., 3:] / 255.0
    photo = np.clip(rgba[..., :3] * a + background * (1 - a), 0, 255).astype(np.uint8)
    return photo, np.where(a[..., 0] > 0.5, 255, 0).astype(np.uint8)


# ---- the backend, no browser ----------------------------------------------------------------------

def test_backend_limits_and_outputs(checkpoint, uploads, tmp_path):
    from volt3d.app_backend import AppBackend, AppLimits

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
    with pytest.raises(ValueError, match=r"^view0.png: 137×137 = [\d.]+ MP, the limit is"):
        few.reconstruct([str(uploads["view0.png"])])
    grid, seen, notes = backend.reconstruct([str(uploads["view0.png"]), str(uploads["photo.jpg"])])
    assert grid.shape == (32, 32, 32) and len(seen) == 2 and seen[0].shape == (64, 64, 3)
    assert "alpha channel" in notes[0] and "estimated" in notes[1]
    paths = backend.export(grid, 0.3)
    assert [p.suffix for p in paths] == [".glb", ".obj", ".binvox"]
    assert all(p.is_file() and tmp_path in p.parents for p in paths)


def test_masks_are_shown_and_the_users_masks_used(checkpoint, uploads, tmp_path):
    from volt3d.app_backend import AppBackend
    from volt3d.app_masks import LAYER_ALPHA, mask_from_layers

    backend = AppBackend(checkpoint, workdir=tmp_path, result_grace_s=60)
    files = [str(uploads[n]) for n in ("view0.png", "photo.jpg", "cluttered.jpg", "notes.png")]
    shown = backend.preview(files)  # every image, even one that cannot be used as it is
    assert all(p.is_file() and tmp_path in p.parents for p in shown.pictures[:3])
    assert shown.pictures[3] is None  # not an image: nothing to show
    picture = np.asarray(Image.open(shown.pictures[2]))
    assert picture.shape == (320, 2 * 320 + 8, 3)  # the photo, a white gap, its mask
    assert shown.notes[0] == "view0.png: mask from the alpha channel"
    assert shown.notes[1].startswith("photo.jpg: mask estimated from the background (confidence ")
    assert re.match(r"⚠ cluttered.jpg: |cluttered.jpg: mask .*\(confidence ", shown.notes[2]), shown.notes
    assert shown.notes[3].startswith("⚠ notes.png: not an image") and len(shown.errors) >= 1
    assert str(tmp_path) not in " ".join(shown.notes)

    files = files[:3]
    given = {files[2]: str(uploads["cluttered-mask.png"])}
    fixed = backend.preview(files, given)
    assert fixed.notes == [*shown.notes[:2], "cluttered.jpg: mask given by you"] and fixed.errors == []
    small = np.asarray(Image.open(uploads["cluttered-mask.png"]).resize((320, 320))) > 127
    shown_mask = np.asarray(Image.open(fixed.pictures[2]))[:, 328:, 0] > 127
    assert (shown_mask == small).mean() > 0.98  # the mask shown is the one given
    _, seen_given, notes = backend.reconstruct(files, given)
    assert notes[2] == "cluttered.jpg: mask given by you"

    image, layer, size = backend.editor_images(files[2], given)  # the mask given, to paint and erase over
    layer = np.asarray(Image.open(layer))
    assert Image.open(image).size == layer.shape[1::-1] == size and layer[..., 3].max() == LAYER_ALPHA
    truth = np.asarray(Image.open(uploads["cluttered-mask.png"])) > 127
    assert np.array_equal(layer[..., 3] > LAYER_ALPHA / 2, truth)
    drawn = layer.copy()
    drawn[:, : layer.shape[1] // 2, 3] = 0  # the eraser over the left half
    mask = mask_from_layers([drawn], layer.shape[1::-1])
    assert mask[:, : layer.shape[1] // 2].max() == 0 and mask.max() == 1
    path = backend.save_mask(mask)
    assert path.parent.parent == tmp_path / "masks"
    _, seen_drawn, notes = backend.reconstruct(files, {files[2]: str(path)})
    assert notes[2] == "cluttered.jpg: mask given by you"
    assert np.array_equal(seen_given[0], seen_drawn[0]) and not np.array_equal(seen_given[2], seen_drawn[2])

    with pytest.raises(ValueError, match="the drawn mask is empty"):
        mask_from_layers([np.zeros_like(layer)], layer.shape[1::-1])
    with pytest.raises(ValueError, match="the mask of cluttered.jpg is no longer on the server"):
        backend.preview(files, {files[2]: str(tmp_path / "gone.png")})
    empty = backend.preview(files, {files[2]: str(backend.save_mask(np.zeros((64, 64))))})
    assert empty.notes[2] == "⚠ drawn-mask.png: the mask of cluttered.jpg is empty (no pixel above 0.5)"
    with pytest.raises(ValueError, match="^drawn-mask.png: the mask of cluttered.jpg is empty"):
        backend.reconstruct(files, {files[2]: str(backend.save_mask(np.zeros((64, 64))))})


def test_example_objects(sample_root, tmp_path):
    from volt3d.app_backend import example_objects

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


def _gallery_images(driver, elem_id: str, n: int, timeout: float = 60.0) -> list[np.ndarray]:
    """The ``n`` images a gallery of the page shows, fetched from the server as the browser did."""
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import WebDriverWait

    def sources(d):
        found = [e.get_attribute("src") for e in d.find_elements(By.CSS_SELECTOR, f"#{elem_id} button img")]
        return found if len(found) == n and all(found) else False

    out = []
    for src in WebDriverWait(driver, timeout).until(sources):
        with urllib.request.urlopen(src, timeout=10) as r:
            out.append(np.asarray(Image.open(BytesIO(r.read())).convert("RGB")))
    return out


def _gallery_once(driver, elem_id: str, n: int, accept, timeout: float = 90.0) -> list[np.ndarray]:
    """The ``n`` images of a gallery once ``accept(images)`` holds (polled: the page changes when the server
    has answered)."""
    from selenium.webdriver.support.ui import WebDriverWait

    found: list[np.ndarray] = []

    def ready(d) -> bool:
        found[:] = _gallery_images(d, elem_id, n)
        return bool(accept(found))

    WebDriverWait(driver, timeout, poll_frequency=1).until(ready)
    return found


def _open_the_mask_editor(driver, wait, label: str) -> None:
    """Open *Replace a mask* (where a warning did not open it already) and pick the image ``label``."""
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support import expected_conditions as ec

    picks = driver.find_elements(By.ID, "volt3d-mask-pick")  # a closed accordion may not render it at all
    if not picks or not picks[0].is_displayed():
        driver.find_element(By.CSS_SELECTOR, "#volt3d-fix button").click()
    box = wait.until(ec.visibility_of_element_located((By.CSS_SELECTOR, "#volt3d-mask-pick input")))
    if box.get_attribute("value") != label:
        box.click()
        # an option's text may hold more than its label (the selected one's check mark)
        option = (By.XPATH, f"//ul//li[contains(normalize-space(), '{label}')]")
        wait.until(ec.element_to_be_clickable(option)).click()
        wait.until(lambda d: box.get_attribute("value") == label)


def _erase_a_band(driver) -> None:
    """Drag the eraser across the picked image in the mask editor, through its centre (from a point on the
    image: a stroke that starts beside it draws nothing)."""
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.by import By

    editor = driver.find_element(By.ID, "volt3d-mask-editor")
    driver.execute_script("arguments[0].scrollIntoView({block: 'center'})", editor)
    editor.find_element(By.CSS_SELECTOR, "button[aria-label='Erase']").click()
    canvas = editor.find_elements(By.CSS_SELECTOR, "canvas")[-1]  # the top one takes the pointer
    step = canvas.size["height"] // 40  # the image fills the canvas's height, less a margin
    # many short moves: a loaded browser may drop some pointer events, and fewer, longer ones erased
    # less of the band than asked (1.5 % of the mask once)
    stroke = ActionChains(driver).move_to_element_with_offset(canvas, -12 * step, 0).click_and_hold()
    for _ in range(24):
        stroke = stroke.move_by_offset(step, 0)
    stroke.release().perform()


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
        names = ["view0.png", "view1.png", "view2.png", "photo.jpg", "cluttered.jpg"]
        paths = "\n".join(str(uploads[n]) for n in names)  # one send_keys, several files
        wait.until(ec.presence_of_element_located(file_input)).send_keys(paths)
        wait.until(lambda d: len(d.find_elements(By.CSS_SELECTOR, "#volt3d-images tbody tr")) == len(names))

        # Each image beside its mask, one note per image: a warning or a confidence for the photos.
        wait.until(ec.text_to_be_present_in_element((By.ID, "volt3d-mask-notes"), "cluttered.jpg"))
        notes = driver.find_element(By.ID, "volt3d-mask-notes").text.splitlines()
        assert len(notes) == len(names), notes
        assert all(n in line for n, line in zip(names, notes, strict=True)), notes
        assert all("alpha channel" in line for line in notes[:3]), notes
        assert "estimated from the background (confidence" in notes[3], notes
        assert re.match(r"⚠ cluttered.jpg: |cluttered.jpg: mask .*\(confidence ", notes[4]), notes
        shown = _gallery_images(driver, "volt3d-masks", len(names))
        assert all(im.shape[1] > 2 * im.shape[0] for im in shown)  # each photo and its mask side by side

        # Replace the cluttered photo's mask by uploading its true mask: shown, then reconstructed with.
        _open_the_mask_editor(driver, wait, "5. cluttered.jpg")
        driver.find_element(By.CSS_SELECTOR, "#volt3d-mask-upload input[type=file]").send_keys(
            str(uploads["cluttered-mask.png"]))
        given = "cluttered.jpg: mask given by you"
        wait.until(ec.text_to_be_present_in_element((By.ID, "volt3d-mask-notes"), given))
        uploaded = _gallery_images(driver, "volt3d-masks", len(names))[4]
        truth = np.asarray(Image.open(uploads["cluttered-mask.png"]).resize((320, 320))) > 127
        assert ((uploaded[:, 328:, 0] > 127) == truth).mean() > 0.98  # the mask shown is the one uploaded
        driver.find_element(By.CSS_SELECTOR, "#volt3d-run").click()
        wait.until(ec.text_to_be_present_in_element((By.ID, "volt3d-status"), "Reconstructed from 5 view(s)"))
        wait.until(ec.presence_of_element_located((By.CSS_SELECTOR, "#volt3d-viewer canvas")))
        wait.until(lambda d: len(d.find_elements(By.CSS_SELECTOR, "#volt3d-downloads tbody tr")) == 3)
        downloads = driver.find_element(By.ID, "volt3d-downloads").text.replace("\n", "")
        assert all(f"reconstruction{ext}" in downloads for ext in (".glb", ".obj", ".binvox")), downloads
        status = driver.find_element(By.ID, "volt3d-status").text
        assert "mask estimated from the background" in status and "alpha channel" in status
        assert given in status
        seen_uploaded = _gallery_images(driver, "volt3d-seen", len(names))
        canvas = driver.find_element(By.CSS_SELECTOR, "#volt3d-viewer canvas")
        assert canvas.size["width"] > 200 and canvas.size["height"] > 200
        shot = REPO / "artifacts" / "app-screenshot.png"
        shot.parent.mkdir(exist_ok=True)

        def drawn_spread(d) -> float:
            """Grey-level spread inside the viewer's canvas on a fresh screenshot of the page's top (0:
            background only)."""
            d.execute_script("window.scrollTo(0, 0)")
            x0, y0, w, h = (round(v) for v in d.execute_script(
                "const r = arguments[0].getBoundingClientRect(); return [r.left, r.top, r.width, r.height]",
                canvas))
            d.save_screenshot(str(shot))
            view = np.asarray(Image.open(shot).convert("RGB"))
            return float(view[y0 + 10 : y0 + h - 10, x0 + 10 : x0 + w - 10].std())

        # The viewer loads the mesh and draws it in software GL: on a loaded machine that takes a while,
        # so poll for the drawing (a fixed 3 s sleep failed once at load 8) instead of sleeping.
        try:
            WebDriverWait(driver, 60, poll_frequency=1).until(lambda d: drawn_spread(d) > 10)
        except TimeoutException:
            pytest.fail(f"the 3D viewer drew nothing but its background (spread {drawn_spread(driver):.1f})")
        if os.environ.get("VOLT3D_APP_SCREENSHOT"):  # refresh the README's picture on request only
            shutil.copy(shot, os.environ["VOLT3D_APP_SCREENSHOT"])

        # Erase a band of that mask in the editor and use it: the mask shown and the view the model sees
        # change.
        def area(picture: np.ndarray) -> int:
            return int((picture[:, 328:, 0] > 127).sum())  # of the mask, the picture's right half

        before = area(uploaded)
        for _ in range(3):  # a stroke the browser took only part of is drawn again over the same band
            _erase_a_band(driver)
            driver.find_element(By.ID, "volt3d-mask-apply").click()
            drawn = _gallery_once(driver, "volt3d-masks", len(names), lambda g, b=before: area(g[4]) < b)
            if area(drawn[4]) < 0.97 * area(uploaded):
                break
            before = area(drawn[4])
        assert 0.3 * area(uploaded) < area(drawn[4]) < 0.97 * area(uploaded)  # a band of the mask erased
        driver.find_element(By.CSS_SELECTOR, "#volt3d-run").click()
        seen_drawn = _gallery_once(driver, "volt3d-seen", len(names),
                                   lambda g: not np.array_equal(g[4], seen_uploaded[4]))
        assert np.array_equal(seen_drawn[0], seen_uploaded[0])  # the other views are as they were
        driver.find_element(By.ID, "volt3d-mask-reset").click()  # back to the automatic mask
        wait.until(lambda d: d.find_element(By.ID, "volt3d-mask-notes").text.splitlines() == notes)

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
