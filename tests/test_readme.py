"""Every command of README.md, run as written, so that the README cannot drift from the code.

The commands are the lines of the README's ``bash`` blocks and its ``python`` blocks (other fenced
blocks are file trees). They run in order in a temporary directory, with ``.venv`` linked to the
environment running the tests and its ``bin`` first on PATH, on tiny data: the only substitutions are
sizes, the numbers after the flags in SIZES, and ``make demo`` gets DEMO_ARGS (a variable the Makefile
documents). The inputs the README assumes (photo1.jpg ..., a.png, b.png) are views of a real object.
Set-up commands (SETUP: apt-get, pip, make setup) change the machine and are not run; they are
checked against .ci/run and the Makefile instead, as is ``make test``, the suite itself. README.md says
all this in "Tests and supported versions".
"""

from __future__ import annotations

import os
import re
import shlex
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
README = REPO / "README.md"
SIZES = {"--per-category": "4", "--max-steps": "1", "--steps": "1", "--views": "1,24"}
DEMO_ARGS = "--per-category 4 --steps 1 --views 1,24 --unseen 1"
SETUP = ("sudo apt-get install", "make setup", "pip install")
NOT_RUN = {"make test": "the test suite itself (CI's .ci/run runs it)"}
SERVERS = {".venv/bin/volt3d app": "http://127.0.0.1:7860"}  # run until the page answers, then stopped


def readme_blocks() -> list[tuple[str, str]]:
    """(language, body) of every fenced block of the README."""
    return re.findall(r"^```(\w*)\n(.*?)^```", README.read_text(), re.S | re.M)


def readme_commands() -> list[str]:
    """The commands of the bash blocks, one per line, without comments."""
    out = []
    for lang, body in readme_blocks():
        if lang == "bash":
            for line in body.replace("\\\n", " ").splitlines():
                tokens = shlex.split(line, comments=True)
                if tokens:
                    out.append(shlex.join(tokens))
    return out


def tiny(command: str) -> list[str]:
    """``command`` with the numbers after the SIZES flags replaced; nothing else changes."""
    tokens = shlex.split(command)
    for i, token in enumerate(tokens[:-1]):
        if token in SIZES:
            tokens[i + 1] = SIZES[token]
    return tokens


def _kind(command: str) -> str:
    if command.startswith(SETUP):
        return "setup"
    if command in NOT_RUN:
        return "not run"
    return "run"


def test_every_readme_command_is_run_or_checked():
    """No README command escapes: each one is run (below), or is set-up or `make test`, checked here
    against what CI and the Makefile actually do."""
    commands = readme_commands()
    assert len(commands) >= 10 and any(c.startswith("volt3d train") for c in commands)
    ci, makefile = (REPO / ".ci" / "run").read_text(), (REPO / "Makefile").read_text()
    assert re.search(r"^make test$", ci, re.M), ".ci/run must run the README's test command"
    torch_pin = re.search(r"^TORCH := (\S+)", makefile, re.M).group(1)
    for command in commands:
        kind = _kind(command)
        if command == "make test":
            assert re.search(r"^test: setup", makefile, re.M)
        elif command.startswith("sudo apt-get install"):
            for package in command.split()[3:]:
                if package.startswith("lib"):  # the renderer's libraries: CI installs the same
                    assert package in ci, f"README asks for {package}; .ci/run does not install it"
        elif command.startswith("pip install torch"):
            assert torch_pin in command, (command, torch_pin)
        elif command.startswith("pip install"):  # the package itself, with extras pyproject.toml defines
            pyproject = (REPO / "pyproject.toml").read_text()
            for extra in re.findall(r"\[([\w,]+)\]", command)[0].split(","):
                assert re.search(rf"^{extra} = \[", pyproject, re.M), (command, extra)
        elif command.startswith("make setup"):
            assert re.search(r"^setup:", makefile, re.M) and "TORCH_INDEX" in makefile
        else:
            assert kind == "run", command


def _inputs(workdir: Path, sample_root: Path) -> None:
    """The files the README's commands read: views of one real object as JPEG, PNG and WebP."""
    from PIL import Image

    views = sorted((sample_root / "ShapeNetRendering").glob("*/*/rendering/*.png"))[:3]
    assert len(views) == 3, sample_root
    rgba = [Image.open(v).convert("RGBA") for v in views]
    white = [Image.alpha_composite(Image.new("RGBA", im.size, (255, 255, 255, 255)), im).convert("RGB")
             for im in rgba]
    white[0].save(workdir / "photo1.jpg", quality=95)
    rgba[1].save(workdir / "photo2.png")
    white[2].save(workdir / "photo3.webp", quality=95)
    rgba[0].save(workdir / "a.png")
    rgba[1].save(workdir / "b.png")


def _port_free(port: int) -> bool:
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) != 0


def _serve_until_answered(argv: list[str], url: str, env: dict, cwd: Path, timeout: float = 240) -> None:
    port = int(url.rsplit(":", 1)[1])
    assert _port_free(port), f"port {port} is taken: the README's {shlex.join(argv)} cannot listen there"
    proc = subprocess.Popen(argv, cwd=cwd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)
    try:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if proc.poll() is not None:
                pytest.fail(f"{shlex.join(argv)} exited {proc.returncode}:\n{proc.stdout.read()[-3000:]}")
            try:
                with urllib.request.urlopen(url, timeout=5) as response:
                    assert response.status == 200 and b"volt3d" in response.read()
                    return
            except OSError:
                time.sleep(1)
        pytest.fail(f"{shlex.join(argv)}: {url} did not answer within {timeout:.0f} s")
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


@pytest.mark.slow
def test_every_readme_command_runs_as_written(tmp_path, sample_root):
    venv_bin = Path(sys.prefix) / "bin"
    if not (venv_bin / "volt3d").is_file():
        pytest.skip(f"no volt3d entry point in {venv_bin}: install the package (make setup)")
    work = tmp_path / "newcomer"
    work.mkdir()
    (work / ".venv").symlink_to(sys.prefix, target_is_directory=True)
    _inputs(work, sample_root)
    env = {**os.environ, "PATH": f"{venv_bin}{os.pathsep}{os.environ.get('PATH', '')}",
           "MPLBACKEND": "Agg"}
    ran = []
    for command in readme_commands():
        if _kind(command) != "run":
            continue
        if command == "make demo":
            argv = ["make", "-C", str(REPO), "-o", "setup", "demo", f"PY={sys.executable}",
                    f"DEMO_DIR={work / 'runs' / 'demo'}", f"DEMO_ARGS={DEMO_ARGS}"]
        else:
            argv = tiny(command)
        if command in SERVERS:
            _serve_until_answered(argv, SERVERS[command], env, work)
        else:
            proc = subprocess.run(argv, cwd=work, env=env, capture_output=True, text=True, timeout=600)
            assert proc.returncode == 0, (f"README command failed: {command}\nran: {shlex.join(argv)}\n"
                                          f"{proc.stdout[-2000:]}\n{proc.stderr[-4000:]}")
        ran.append(command)
    for lang, body in readme_blocks():
        if lang == "python":
            script = work / "readme_example.py"
            script.write_text(body)
            proc = subprocess.run([sys.executable, script.name], cwd=work, env=env, capture_output=True,
                                  text=True, timeout=600)
            assert proc.returncode == 0, f"README python block failed:\n{body}\n{proc.stderr[-4000:]}"
            ran.append("python block")
    # what the commands were for: the files they promise
    assert (work / "my_object.glb").stat().st_size > 0 and (work / "object.glb").stat().st_size > 0
    assert (work / "runs" / "evolt" / "eval" / "results.json").is_file()
    assert (work / "runs" / "evolt" / "analysis" / "analysis.json").is_file()
    assert (work / "runs" / "evolt" / "report.html").is_file()
    assert (work / "runs" / "demo" / "report.html").is_file()
    assert (work / "runs" / "evolt-ddp" / "checkpoints" / "best").is_dir()
    assert "make demo" in ran and "python block" in ran
