"""A tiny model registry in the manner of timm: ``create_model(name, preset, **overrides)``.

Each model module registers one builder per name with :func:`register_model`, together with the
function that gives the model's config dataclass for a preset (what ``volt3d config keys`` lists and
what the builder starts from) and the model's name in the paper (what reports print). A builder has
the signature ``builder(preset: str, **overrides) -> nn.Module``; it is the only code that reads a
preset, and it rejects overrides it does not know.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch.nn as nn


@dataclass(frozen=True)
class _Entry:
    builder: Callable[..., nn.Module]
    config: Callable[[str], Any]
    display: str


_MODELS: dict[str, _Entry] = {}


def register_model(name: str, *, config: Callable[[str], Any], display: str):
    """Decorator: register ``builder(preset, **overrides)`` under ``name``, with ``config(preset)`` (the
    config dataclass instance the builder starts from) and ``display`` (the paper's name, e.g. "EVolT")."""

    def wrap(builder: Callable[..., nn.Module]) -> Callable[..., nn.Module]:
        if name in _MODELS:
            raise ValueError(f"model {name!r} is registered twice")
        _MODELS[name] = _Entry(builder, config, display)
        return builder

    return wrap


def _ensure_loaded() -> None:
    # Importing the package imports every model module, which registers its builders.
    import volt3d.models  # noqa: F401


def list_models() -> list[str]:
    """Names of all registered models, sorted."""
    _ensure_loaded()
    return sorted(_MODELS)


def _entry(name: str) -> _Entry:
    _ensure_loaded()
    if name not in _MODELS:
        raise KeyError(f"unknown model {name!r}; registered models: {', '.join(sorted(_MODELS))}")
    return _MODELS[name]


def create_model(name: str, preset: str = "small", **overrides) -> nn.Module:
    """Build model ``name`` with ``preset`` ("small" or "paper") and keyword overrides."""
    model = _entry(name).builder(preset, **overrides)
    # What a checkpoint needs to rebuild this exact model (see volt3d.checkpoint).
    model.volt3d_spec = {"name": name, "preset": preset, "overrides": dict(overrides)}
    return model


def model_config(name: str, preset: str = "small") -> Any:
    """The config dataclass instance that ``create_model(name, preset)`` builds its model from."""
    return _entry(name).config(preset)


def display_name(name: str) -> str:
    """The paper's name of the registered model ``name``: ``evolt`` -> ``EVolT``, ``r2n2`` -> ``3D-R2N2``."""
    return _entry(name).display
