"""Load test of ``volt3d app`` on 127.0.0.1 (issue 13; docs/reliability.md): concurrent clients uploading the
same images, then one client sending a heavy request while light ones wait.

    python benchmarks/bench_app_load.py                         # 20 clients x 3 identical requests + probe
    python benchmarks/bench_app_load.py --clients 4 --requests 1 --out /tmp/quick.json
    PYTHONPATH=OLD/src python benchmarks/bench_app_load.py --out /tmp/before.json   # an older checkout

Each client is a ``gradio_client.Client`` (upload, queue, event stream, then the download of every output
file, as a browser does) in its own thread. Bounded: at most clients x requests requests plus the probe,
a deadline (``--deadline`` s) after which every request still running counts as failed, and the server
(a ``volt3d app`` subprocess with TMPDIR and HOME of its own) is stopped at the end (SIGINT, SIGKILL after
20 s). Writes JSON: requests ok / failed with their errors, latency percentiles, the server's peak RSS
(VmHWM), the files under its TMPDIR after start-up, after the load, and after exit; the probe's light
request latencies and what the heavy one got; the load average before and after.
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import json
import os
import platform
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request
from pathlib import Path

import numpy as np
from PIL import Image

REPO = Path(__file__).resolve().parents[1]
SAMPLE = REPO.parent / "shared" / "data" / "shapenet-r2n2-sample"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def files_under(folder: Path) -> int:
    return sum(1 for p in folder.rglob("*") if p.is_file())


def file_kinds(folder: Path) -> dict[str, int]:
    """How many files of each name (the app's names are fixed: reconstruction.glb, view00.png, ...)."""
    counts: dict[str, int] = {}
    for p in folder.rglob("*"):
        if p.is_file():
            name = p.name if len(p.name) < 40 else "(long name)"
            counts[name] = counts.get(name, 0) + 1
    return dict(sorted(counts.items(), key=lambda kv: -kv[1])[:12])


def peak_rss_mib(pid: int) -> float | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    except OSError:
        return None
    return None


def wait_http(url: str, proc: subprocess.Popen, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise SystemExit(f"volt3d app exited with {proc.returncode}:\n{proc.stdout.read()[-3000:]}")
        try:
            with urllib.request.urlopen(url, timeout=2) as r:
                if r.status == 200:
                    return
        except OSError:
            time.sleep(0.5)
    raise SystemExit(f"volt3d app did not answer on {url} within {timeout:.0f} s")


def make_images(folder: Path, sides: list[int]) -> tuple[list[Path], dict[int, Path]]:
    """Three R2N2 renders (the identical upload of every client) and a photo-like JPEG of each side."""
    renders = sorted((SAMPLE / "ShapeNetRendering").glob("03001627/*/rendering/0[0-2].png"))
    if len(renders) < 3:
        raise SystemExit(f"needs the R2N2 sample at {SAMPLE}")
    light = [Path(shutil.copy(p, folder / f"view{i}.png")) for i, p in enumerate(renders)]
    rgba = np.asarray(Image.open(renders[0]).convert("RGBA")).astype(np.float32)
    a = rgba[..., 3:] / 255.0
    photo = Image.fromarray((rgba[..., :3] * a + 250 * (1 - a)).astype(np.uint8))
    heavy = {side: folder / f"large{side}.jpg" for side in sides}
    for side, path in heavy.items():
        photo.resize((side, side), Image.BILINEAR).save(path, quality=85)
    return light, heavy


def client_request(url: str, images: list[Path], download: Path, timeout: float) -> dict:
    """One Reconstruct press: upload, run, and fetch every output file; raises on any failure."""
    from gradio_client import Client, handle_file

    t = time.perf_counter()
    client = Client(url, verbose=False, download_files=str(download), analytics_enabled=False,
                    httpx_kwargs={"timeout": timeout})
    try:
        job = client.submit([handle_file(str(p)) for p in images], 0.3, api_name="/run")
        viewer, seen, downloads, status = job.result(timeout=timeout)[:4]
    finally:
        client.close()
    if not str(status).startswith(f"Reconstructed from {len(images)} view(s)"):
        raise AssertionError(f"unexpected status {str(status)[:200]!r}")
    outputs = [viewer, *downloads, *[s["image"] if isinstance(s, dict) else s[0] for s in seen]]
    for f in outputs:
        path = Path(f["path"] if isinstance(f, dict) else f)
        if not path.is_file() or path.stat().st_size == 0:
            raise AssertionError(f"output {path.name} missing or empty")
    return {"seconds": time.perf_counter() - t, "outputs": len(outputs)}


def run_clients(url: str, jobs: list[list[Path]], download: Path, workers: int, deadline: float,
                timeout: float) -> list[dict]:
    results: list[dict] = [{} for _ in jobs]
    pool = cf.ThreadPoolExecutor(workers)
    futures = {pool.submit(client_request, url, images, download / str(i), timeout): i
               for i, images in enumerate(jobs)}
    try:
        for fut in cf.as_completed(futures, timeout=max(1.0, deadline - time.monotonic())):
            i = futures[fut]
            try:
                results[i] = {"ok": True, **fut.result()}
            except Exception as e:  # noqa: BLE001  (every failure is counted and reported)
                results[i] = {"ok": False, "error": f"{type(e).__name__}: {e}"[:300]}
    except cf.TimeoutError:
        pass
    for fut, i in futures.items():
        if not results[i]:
            fut.cancel()
            results[i] = {"ok": False, "error": "still running at the deadline"}
    pool.shutdown(wait=False, cancel_futures=True)
    return results


def percentiles(xs: list[float]) -> dict:
    if not xs:
        return {}
    return {f"p{q}": round(float(np.percentile(xs, q)), 3) for q in (50, 90, 100)}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--clients", type=int, default=20, help="concurrent clients (default 20)")
    p.add_argument("--requests", type=int, default=3, help="identical requests per client (default 3)")
    p.add_argument("--checkpoint", default="evolt-small")
    p.add_argument("--heavy-images", type=int, default=24, help="images of the probe's heavy request")
    p.add_argument("--heavy-sides", default="4000,2000",
                   help="one probe per side of the heavy images, px (default 4000,2000: 384 MP, over the "
                        "default budget of 100 MP per request, and 96 MP, within it)")
    p.add_argument("--light", type=int, default=3, help="1-image requests sent while the heavy one runs")
    p.add_argument("--deadline", type=float, default=420.0, help="seconds for the whole load phase")
    p.add_argument("--out", type=Path, default=REPO / "benchmarks" / "app_load.json")
    p.add_argument("--app-args", default="--keep-minutes 1",
                   help="extra arguments of volt3d app (default --keep-minutes 1, so that the sweep shows)")
    p.add_argument("--wait-sweep", type=float, default=130.0,
                   help="seconds to wait after the load before counting the files again (0: do not)")
    args = p.parse_args()

    work = Path(tempfile.mkdtemp(prefix="volt3d-bench-app-"))
    tmp, home, download = work / "tmp", work / "home", work / "download"
    for d in (tmp, home, download):
        d.mkdir()
    sides = [int(x) for x in args.heavy_sides.split(",") if x]
    light, heavy = make_images(work, sides)
    port = free_port()
    env = {**os.environ, "TMPDIR": str(tmp), "HOME": str(home), "PYTHONUNBUFFERED": "1",
           "GRADIO_ANALYTICS_ENABLED": "False", "HF_HUB_OFFLINE": "1"}
    os.environ.update(GRADIO_ANALYTICS_ENABLED="False", HF_HUB_OFFLINE="1")
    cmd = [sys.executable, "-m", "volt3d.cli", "app", "--checkpoint", args.checkpoint, "--port", str(port),
           "--device", "cpu", *args.app_args.split()]
    record: dict = {"command": " ".join(sys.argv), "machine": f"{platform.node()} {platform.machine()}, "
                    f"{os.cpu_count()} cores", "load_before": os.getloadavg(), "server": " ".join(cmd[1:]),
                    "clients": args.clients, "requests_per_client": args.requests}
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    log: list[str] = []
    threading.Thread(target=lambda: log.extend(proc.stdout), daemon=True).start()
    url = f"http://127.0.0.1:{port}/"
    try:
        wait_http(url, proc, 180)
        record["files_after_start"] = files_under(tmp)
        t0 = time.perf_counter()
        deadline = time.monotonic() + args.deadline
        jobs = [light] * (args.clients * args.requests)
        load = run_clients(url, jobs, download, args.clients, deadline, timeout=args.deadline)
        record["load"] = {"requests": len(load), "ok": sum(r["ok"] for r in load),
                          "failed": sum(not r["ok"] for r in load),
                          "wall_s": round(time.perf_counter() - t0, 1),
                          "seconds": percentiles([r["seconds"] for r in load if r["ok"]]),
                          "errors": sorted({r["error"] for r in load if not r["ok"]})[:10]}
        record["files_after_load"] = files_under(tmp)

        # The probes: a heavy request, then light ones a second later; how long do the light ones wait?
        record["probes"] = []
        for side in sides:
            pool = cf.ThreadPoolExecutor(1)
            t_heavy = time.perf_counter()
            heavy_fut = pool.submit(run_clients, url, [[heavy[side]] * args.heavy_images], download / "heavy",
                                    1, time.monotonic() + 180, 180)
            time.sleep(1.0)
            lights = run_clients(url, [light[:1]] * args.light, download / "light", args.light,
                                 time.monotonic() + 180, 180)
            heavy_result = heavy_fut.result()[0]
            heavy_result["seconds_total"] = round(time.perf_counter() - t_heavy, 2)
            pool.shutdown()
            record["probes"].append({
                "heavy": {"images": args.heavy_images, "side": side,
                          "megapixels": round(args.heavy_images * side * side / 1e6), **heavy_result},
                "light_ok": sum(r["ok"] for r in lights),
                "light_seconds": [round(r.get("seconds", float("nan")), 2) for r in lights],
                "light_errors": sorted({r["error"] for r in lights if not r["ok"]})})
        record["files_after_probe"] = files_under(tmp)
        record["file_kinds_after_probe"] = file_kinds(tmp)
        record["server_peak_rss_mib"] = peak_rss_mib(proc.pid)
        if args.wait_sweep > 0:  # the app's own files go after 30 s, Gradio's after --keep-minutes
            time.sleep(args.wait_sweep)
            record["files_after_sweep"] = files_under(tmp)
            record["file_kinds_after_sweep"] = file_kinds(tmp)
            record["sweep_wait_s"] = args.wait_sweep
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
    time.sleep(0.5)
    record["files_after_exit"] = files_under(tmp)
    record["load_after"] = os.getloadavg()
    record["server_log_tail"] = [line.rstrip() for line in log[-15:]]
    record["server_log_errors"] = sorted({line.strip()[:200] for line in log
                                          if "Error" in line or "error" in line})[:10]
    shutil.rmtree(work, ignore_errors=True)
    args.out.write_text(json.dumps(record, indent=1) + "\n")
    keys = ("load", "probes", "files_after_start", "files_after_load", "files_after_probe",
            "files_after_sweep", "files_after_exit", "server_peak_rss_mib")
    print(json.dumps({k: record[k] for k in keys if k in record}, indent=1))
    return 0 if record.get("load", {}).get("failed", 1) == 0 else 1


if __name__ == "__main__":
    raise SystemExit(main())
