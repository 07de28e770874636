"""``volt3d app``: a local web page (Gradio) to reconstruct an object from uploaded images.

Upload 1–24 images of one object (or load an example object from a ShapeNet-R2N2-format root such
as the procedural test set): the page shows each image beside its mask, how the mask was obtained and
a warning where it is unsure, and lets the user replace any mask (upload one, or draw and erase over the
image); *Reconstruct* then uses those masks and shows the views as the model saw them after
preprocessing, the mesh in a 3D viewer (``gr.Model3D``, .glb) and downloads (.glb, .obj, .binvox); the
threshold slider re-meshes the same prediction without running the model again. The work, free of
Gradio, is ``volt3d.app_backend``; the page is ``volt3d.app_ui``; this module is the server (:func:`serve`).

Offline by construction: analytics off, no share link, no hub, no server-side rendering. Every
file the app writes (uploads, masks, framed views, meshes) goes to one temporary directory of its own,
``volt3d-app-*`` under the system temp directory: Gradio's cache is its ``cache/`` (uploads, and the
copies of what the app returns, which Gradio serves), the app's own per-request files its ``results/``,
``previews/`` and ``masks/``.

Under load (``benchmarks/bench_app_load.py``, ``docs/reliability.md``): ``AppLimits.concurrency`` requests
are prepared at once while the model runs one at a time behind a lock; each request has a pixel budget
(checked from the image headers, before anything is decoded) and a time budget, so one client cannot hold
the others up; the files a request writes (meshes, the views as the model saw them, the images beside their
masks, each under a folder of its own, so identical requests never write the same file) are removed
``result_grace_s`` after the reply (Gradio copies them into its cache as it replies), the masks a user drew,
the uploads (shared by identical uploads: content-addressed) and Gradio's copies ``keep_seconds`` after they
were made (Gradio's ``delete_cache``). A rejected request is one line in the server's log (its traceback with
``--debug``). Two work-arounds for Gradio (6.x): images are handed to it as files, not arrays, because it
writes arrays into its cache under their content hash without a temporary name, so two identical requests
rewrote one file while it was being sent (a dropped response); and the upload boxes are ``gr.File`` with
their own preprocessing (``volt3d.app_ui.uploaded_paths``), because the stock one leaves an empty ``tmp*``
file in the cache for every file of every request (it makes a temporary file it never uses).
"""

from __future__ import annotations

import errno
import logging
import os
import shutil
import signal
import socket
import sys
import tempfile
import threading
from pathlib import Path
from typing import Any

from volt3d.app_backend import AppLimits
from volt3d.app_ui import build_app, import_gradio

logger = logging.getLogger(__name__)


def launch_kwargs(host: str, port: int, limits: AppLimits) -> dict[str, Any]:
    """What ``Blocks.launch`` gets: local only, no share link, no server-side rendering, no MCP server, no
    PWA, no monitoring endpoint. ``mcp_server`` is the newest of these keywords (Gradio 5.28); the ``app``
    extra asks ``gradio>=6.4``, the first release whose viewer draws the mesh in ``tests/test_app_browser.py``
    (``tests/test_min_versions.py`` checks the installed Gradio)."""
    return dict(server_name=host, server_port=port, share=False, inbrowser=False,
                max_file_size=limits.max_bytes, ssr_mode=False, mcp_server=False, pwa=False,
                enable_monitoring=False, show_error=True)


def port_in_use(host: str, port: int) -> OSError:
    return OSError(errno.EADDRINUSE, f"port {port} on {host} is in use (another volt3d app?); pass --port")


def check_port(host: str, port: int) -> None:
    """OSError where ``host``:``port`` cannot be listened on: :func:`port_in_use` where another server has it
    (checked as uvicorn binds, with SO_REUSEADDR, so that a port just closed counts as free)."""
    try:
        family, kind, proto, _, address = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)[0]
    except socket.gaierror as e:
        raise OSError(errno.EADDRNOTAVAIL, f"--host {host}: not an address to listen on ({e.strerror})") \
            from None
    with socket.socket(family, kind, proto) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(address)
        except OSError as e:
            if e.errno == errno.EADDRINUSE:
                raise port_in_use(host, port) from None
            raise OSError(e.errno, f"cannot listen on {host} port {port} ({e.strerror}): pass --host or "
                                   "--port") from None


def serve(checkpoint: str | os.PathLike, *, host: str = "127.0.0.1", port: int = 7860,
          data_root: str | os.PathLike | None = None, limits: AppLimits | None = None,
          device: str = "auto", fast: bool = True, compile: bool = False, debug: bool = False) -> None:
    """Build the page and serve it until interrupted; the temporary directory is removed on exit. Gradio is
    imported and the port checked (:func:`check_port`) before the model is loaded; ``debug``: rejected
    requests are logged with their traceback (else one line each)."""
    limits = limits or AppLimits()
    workdir = Path(tempfile.mkdtemp(prefix="volt3d-app-"))
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))  # so that `finally` removes workdir
    try:
        import_gradio(workdir)
        check_port(host, port)
        demo = build_app(checkpoint, workdir=workdir, data_root=data_root, limits=limits, device=device,
                         fast=fast, compile=compile, debug=debug)
        logger.info(f"files go to {workdir}")
        demo.queue(default_concurrency_limit=limits.concurrency, max_size=limits.queue_size)
        try:
            demo.launch(**launch_kwargs(host, port, limits))
        except OSError as e:
            if "Cannot find empty port" in str(e):  # Gradio's words: another server took it after check_port
                raise port_in_use(host, port) from None
            raise
    finally:
        shutil.rmtree(workdir, ignore_errors=True)
