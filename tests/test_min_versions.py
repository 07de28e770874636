"""The minimum versions pyproject.toml declares cover what the code calls: each test fails on a release
older than the floor (`make test-min` runs the suite at exactly the floors), and the floors are no lower
than the releases that added these APIs."""

from __future__ import annotations

import inspect
import re
from importlib import metadata
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def _floors() -> dict[str, tuple[int, ...]]:
    text = (REPO / "pyproject.toml").read_text()
    project = text[text.index("[project]"):text.index("[project.scripts]")]
    return {name.lower(): tuple(int(x) for x in floor.split("."))
            for name, floor in re.findall(r'"([A-Za-z0-9_.\-]+)>=([0-9.]+)"', project)}


def _version(name: str) -> tuple[int, ...]:
    return tuple(int(x) for x in re.findall(r"\d+", metadata.version(name))[:3])


def test_floors_are_the_releases_that_added_what_the_code_uses():
    floors = _floors()
    assert floors["pillow"] >= (10, 1)  # Image.has_transparency_data
    assert floors["trimesh"] >= (4, 4, 9)  # Scene.to_geometry
    assert floors["gradio"] >= (6, 4)  # Blocks.launch(mcp_server=...) (5.28); Model3D draws the mesh (6.4)
    assert floors["torch"] <= (2, 13)  # the pinned build (Makefile TORCH) must satisfy the range


def test_the_installed_versions_meet_the_floors():
    for name, floor in _floors().items():
        try:
            installed = _version(name)
        except metadata.PackageNotFoundError:
            continue  # an extra that is not installed
        assert installed[: len(floor)] >= floor, (name, installed, floor)


def test_pillow_has_transparency_data():
    from PIL import Image

    assert Image.new("RGBA", (2, 2)).has_transparency_data
    assert not Image.new("RGB", (2, 2)).has_transparency_data


def test_trimesh_scene_to_geometry():
    import trimesh

    scene = trimesh.Scene([trimesh.creation.box()])
    assert isinstance(scene.to_geometry(), trimesh.Trimesh)


def test_gradio_launch_takes_every_keyword_the_app_passes():
    gr = pytest.importorskip("gradio")
    from volt3d.app import AppLimits, launch_kwargs

    accepted = inspect.signature(gr.Blocks.launch).parameters
    missing = sorted(set(launch_kwargs("127.0.0.1", 7860, AppLimits())) - set(accepted))
    assert not missing, f"gradio {gr.__version__} lacks launch({', '.join(missing)})"
