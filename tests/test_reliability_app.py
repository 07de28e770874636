"""Reliability of `volt3d app` (docs/reliability.md): concurrent identical requests all succeed, the model
runs one request at a time, a request's files go after it, per-request pixel and time budgets, every bad
upload a message naming the user's file and one line in the server's log, a busy port one error line. The
load test (20 HTTP clients) is benchmarks/bench_app_load.py."""

from __future__ import annotations

import logging
import shutil
import socket
import tempfile
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest
from reliability import cli, one_error_line, tiny_checkpoint

from volt3d import app as app_module
from volt3d import app_backend, app_ui
from volt3d.app_backend import AppBackend, AppLimits

pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory) -> Path:
    return tiny_checkpoint(tmp_path_factory.mktemp("ckpt") / "best")


@pytest.fixture(scope="module")
def uploads(sample_root, tmp_path_factory) -> dict[str, str]:
    folder = tmp_path_factory.mktemp("uploads")
    renders = sorted((sample_root / "ShapeNetRendering").glob("03001627/*/rendering/0[0-2].png"))
    out = {f"view{i}.png": str(shutil.copy(p, folder / f"view{i}.png")) for i, p in enumerate(renders)}
    (folder / "notes.png").write_text("not a picture\n")
    (folder / "cut.png").write_bytes(Path(renders[0]).read_bytes()[:300])
    out.update(notes=str(folder / "notes.png"), cut=str(folder / "cut.png"))
    return out


def backend(ckpt, workdir: Path, **limits) -> AppBackend:
    return AppBackend(ckpt, workdir=workdir, limits=AppLimits(**limits), device="cpu", result_grace_s=0.2)


def views(uploads) -> list[str]:
    return [uploads[f"view{i}.png"] for i in range(3)]


def files_under(folder: Path) -> list[Path]:
    return [p for p in folder.rglob("*") if p.is_file()]


def test_concurrent_identical_requests_all_succeed_one_model_call_at_a_time(ckpt, uploads, tmp_path, fault):
    case = fault("app", "8 identical requests at once (threads), the same 3 images each")
    b = backend(ckpt, tmp_path)
    active, most = [0], [0]
    lock = threading.Lock()
    runner = b.model.runner

    def watched(x):
        with lock:
            active[0] += 1
            most[0] = max(most[0], active[0])
        time.sleep(0.02)  # long enough for an unguarded second call to overlap
        try:
            return runner(x)
        finally:
            with lock:
                active[0] -= 1

    b.model.runner = watched
    with ThreadPoolExecutor(8) as pool:
        replies = list(pool.map(lambda _: b.handle(views(uploads), 0.3), range(8)))
    assert most[0] == 1
    assert len({r.folder for r in replies}) == 8
    for r in replies:
        np.testing.assert_array_equal(r.grid, replies[0].grid)
        assert [p.suffix for p in r.paths] == [".glb", ".obj", ".binvox"] and len(r.seen) == 3
        assert all(p.suffix == ".png" and p.parent == r.folder for p in r.seen)  # files, never arrays
    case.saw("8 of 8 reconstructed, identical grids; each request in a folder of its own; the model ran one "
             "request at a time (at most 1 inside it)")
    time.sleep(0.6)
    assert files_under(tmp_path) == []
    case.kept("yes: every request answered; its files removed 0.2 s (the grace) after it")


def test_a_failed_request_leaves_no_file(ckpt, uploads, tmp_path, fault):
    case = fault("app", "a request whose second image is a truncated PNG")
    b = backend(ckpt, tmp_path)
    with pytest.raises(ValueError) as e:
        b.handle([uploads["view0.png"], uploads["cut"]], 0.3)
    assert case.saw(str(e.value)).startswith("cut.png: ")
    assert files_under(tmp_path) == []
    case.kept("yes: nothing left on the server")

    case = fault("app", "re-meshing at a threshold above every voxel")
    grid = b.reconstruct(views(uploads))[0]
    with pytest.raises(ValueError) as e:
        b.export(grid, round(float(grid.max()) + 0.01, 2))
    assert "no voxel is above threshold" in case.saw(str(e.value))
    assert files_under(tmp_path) == []
    case.kept("yes: nothing left; the previous mesh stays on the page")


def test_a_request_over_its_pixel_budget_is_refused_before_decoding(ckpt, uploads, tmp_path, monkeypatch,
                                                                   fault):
    case = fault("app", "3 images of 137² px each with a budget of 50,000 px per request")
    b = backend(ckpt, tmp_path, max_request_pixels=50_000)
    decoded = []
    monkeypatch.setattr(app_backend, "read_view", lambda *a, **k: decoded.append(a))
    with pytest.raises(ValueError) as e:
        b.reconstruct(views(uploads))
    assert "3 images of 0.1 MP in all; the limit per request is 0.1 MP" in case.saw(str(e.value))
    assert decoded == []
    case.kept("n/a: refused from the headers, before any image was decoded")


def test_a_request_over_its_time_budget_is_stopped(ckpt, uploads, tmp_path, fault):
    case = fault("app", "a request whose images take longer to prepare than its time budget")
    b = backend(ckpt, tmp_path, max_request_seconds=1e-6)
    with pytest.raises(ValueError) as e:
        b.handle(views(uploads), 0.3)
    assert "took longer than this request's 1e-06 s budget (1 of 3 done)" in case.saw(str(e.value))
    assert files_under(tmp_path) == []
    case.kept("yes: the slot is freed for the next request; nothing left")


UPLOADS = {
    "no image at all": (lambda u: [], {}, "Upload 1 to 24 images"),
    "25 images (the limit is 24)": (lambda u: [u["view0.png"]] * 25, {},
                                    "25 images uploaded; the limit is 24"),
    "a text file named notes.png": (lambda u: [u["notes"]], {}, "notes.png: not an image"),
    "a file of a type that is not an image (readme.txt)": (lambda u: ["/srv/readme.txt"], {},
                                                           "readme.txt: not an image"),
    "an upload that expired (removed after `--keep-minutes`) before Reconstruct was pressed": (
        lambda u: [str(Path(u["view0.png"]).with_name("expired.png"))], {"keep_seconds": 600},
        "expired.png: no longer on the server (uploads are kept 10 min): upload it again."),
    "an image over the per-file byte limit": (lambda u: [u["view0.png"]], {"max_bytes": 1000},
                                              "view0.png: file is"),
    "an image over the per-image pixel limit": (lambda u: [u["view0.png"]], {"max_pixels": 10_000},
                                                "view0.png: 137×137 = "),
}


@pytest.mark.parametrize("name", list(UPLOADS))
def test_a_bad_upload_is_a_message_naming_the_users_file(name, ckpt, uploads, tmp_path, fault):
    case = fault("app", name)
    files, limits, expected = UPLOADS[name]
    b = backend(ckpt, tmp_path, **limits)
    with pytest.raises(ValueError) as e:
        b.handle(files(uploads), 0.3)
    message = case.saw(str(e.value))
    assert expected in message and str(tmp_path) not in message and "/uploads" not in message
    assert files_under(tmp_path) == []
    case.kept("yes: nothing left on the server; the page keeps its state")


def test_limits_outside_their_domain_are_one_line(capsys, fault):
    case = fault("app", "`volt3d app --concurrency 0`")
    code, err = cli(capsys, "app", "--concurrency", 0)
    line = case.saw(one_error_line(err, "app"))
    assert code == 1 and "--concurrency: expected an integer >= 1, found 0" in line
    case.kept("n/a: refused before the server starts")


@pytest.fixture
def serve_here(tmp_path, monkeypatch) -> Path:
    """`volt3d app` run in this process: its temporary directory under the returned folder (checked empty
    afterwards by the tests), the environment it sets for Gradio restored, pytest's SIGTERM handler kept."""
    temp = tmp_path / "temp"
    temp.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(temp))
    for name in ("GRADIO_TEMP_DIR", "GRADIO_ANALYTICS_ENABLED", "MPLCONFIGDIR"):
        monkeypatch.setenv(name, str(tmp_path / name.lower()))
    monkeypatch.setattr(app_module.signal, "signal", lambda *a: None)
    return temp


def busy(port: int) -> str:
    return f"volt3d app: error: port {port} on 127.0.0.1 is in use (another volt3d app?); pass --port"


def test_a_second_app_on_a_busy_port_is_one_line(ckpt, serve_here, capsys, monkeypatch, fault):
    case = fault("app", "a second `volt3d app` on the port of a server already listening there")
    loaded = []
    monkeypatch.setattr(app_ui, "AppBackend", lambda *a, **k: loaded.append(a))
    with socket.socket() as other:
        other.bind(("127.0.0.1", 0))
        other.listen()
        port = other.getsockname()[1]
        code, err = cli(capsys, "app", "--checkpoint", ckpt, "--port", port)
        line = one_error_line(err, "app")
        assert line == busy(port) and code == 1 and "GRADIO_SERVER_PORT" not in err and "launch()" not in err
        case.saw(line.replace(f"port {port}", "port N"))
        assert loaded == [] and list(serve_here.iterdir()) == []
        with socket.create_connection(("127.0.0.1", port), timeout=1):
            pass  # the first server still listens
    case.kept("yes: refused before the model is loaded; the server on that port keeps it; no temporary "
              "directory left")


def test_a_port_taken_after_the_check_is_the_same_line(ckpt, serve_here, capsys, monkeypatch, fault):
    case = fault("app", "a second `volt3d app` whose port is taken between its check and Gradio's launch")
    monkeypatch.setattr(app_module, "check_port", lambda host, port: None)
    with socket.socket() as other:
        other.bind(("127.0.0.1", 0))
        other.listen()
        port = other.getsockname()[1]
        code, err = cli(capsys, "app", "--checkpoint", ckpt, "--port", port, "--device", "cpu")
    line = one_error_line(err, "app")
    assert line == busy(port) and code == 1 and "GRADIO_SERVER_PORT" not in err and "launch()" not in err
    case.saw(line.replace(f"port {port}", "port N"))
    assert list(serve_here.iterdir()) == []
    case.kept("yes: no temporary directory left")


def test_a_rejected_upload_is_one_line_in_the_server_log(ckpt, uploads, tmp_path, caplog, monkeypatch, fault):
    monkeypatch.setenv("GRADIO_ANALYTICS_ENABLED", "False")
    gr = pytest.importorskip("gradio")
    case = fault("app", "a rejected upload (a text file named notes.png), in the server's console")
    page = app_ui.Page(gr, backend(ckpt, tmp_path), {})
    with caplog.at_level(logging.INFO, logger="volt3d"):
        shown = page.show_masks([uploads["notes"]], {})  # on upload: the masks it would have
        with pytest.raises(gr.Error) as e:
            page.run([uploads["notes"]], 0.3, {})  # on Reconstruct
    logged = [r for r in caplog.records if r.name.startswith("volt3d")]
    message = "notes.png: not an image (the contents are not in any format PIL reads)"
    assert [r.getMessage() for r in logged] == [f"rejected {w}: {message}" for w in ("an image", "a request")]
    assert [r.exc_info for r in logged] == [None, None] and not e.value.print_exception  # no traceback
    assert shown[1] == f"- ⚠ {message}" and e.value.message == message  # what the page shows
    case.saw(logged[-1].getMessage())
    case.kept("yes: the page shows the message; the server goes on")

    case = fault("app", "the same with `volt3d app --debug`")
    caplog.clear()
    page = app_ui.Page(gr, backend(ckpt, tmp_path), {}, debug=True)
    with caplog.at_level(logging.INFO, logger="volt3d"), pytest.raises(gr.Error):
        page.run([uploads["notes"]], 0.3, {})
    (record,) = [r for r in caplog.records if r.name.startswith("volt3d")]
    lines = logging.Formatter().format(record).splitlines()
    assert lines[0] == f"rejected a request: {message}" and lines[1] == "Traceback (most recent call last):"
    case.saw(f"{lines[0]} / {lines[1]} … / {lines[-1]}")
    case.kept("yes: as without --debug")


@pytest.mark.slow
def test_concurrent_identical_uploads_over_http(ckpt, uploads, tmp_path, monkeypatch, fault):
    """The page served on 127.0.0.1, 6 clients uploading the same images at once, every output downloaded."""
    pytest.importorskip("gradio")
    from gradio_client import Client, handle_file

    case = fault("app", "6 HTTP clients at once uploading the same 3 images (upload, queue, every download)")
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    demo = app_ui.build_app(ckpt, workdir=work, limits=AppLimits(), device="cpu")
    demo.queue(default_concurrency_limit=2, max_size=16)
    _, url, _ = demo.launch(prevent_thread_lock=True, server_name="127.0.0.1", server_port=None, quiet=True,
                            **{k: v for k, v in app_module.launch_kwargs("127.0.0.1", 0, AppLimits()).items()
                               if k not in ("server_name", "server_port")})
    client = Client(url, verbose=False, download_files=str(tmp_path / "downloads"), analytics_enabled=False)
    try:  # one client, 6 jobs at once: each uploads, queues and downloads on its own connection
        images = [handle_file(p) for p in views(uploads)]
        jobs = [client.submit(images, 0.3, api_name="/run") for _ in range(6)]
        counts = []
        for job in jobs:
            viewer, seen, downloads, status = job.result(timeout=120)[:4]
            assert str(status).startswith("Reconstructed from 3 view(s)")
            outputs = [viewer, *downloads, *[s["image"] if isinstance(s, dict) else s[0] for s in seen]]
            for f in outputs:
                path = Path(f["path"] if isinstance(f, dict) else f)
                assert path.is_file() and path.stat().st_size > 0, path
            counts.append(len(outputs))
    finally:
        client.close()
        demo.close()
    assert counts == [7] * 6
    empty = [p for p in work.rglob("tmp*") if p.is_file() and p.stat().st_size == 0]
    assert empty == []  # gr.File's own preprocessing leaves one per uploaded file
    case.saw("6 of 6 answered, each with its 7 files (mesh, 3 downloads, 3 views) complete")
    case.kept("yes: no request dropped; no empty temporary left per upload")
