"""A tiny model registry in the manner of timm: ``create_model(name, preset, **overrides)``.

Each model module registers one builder per name with :func:`register_model`. A builder has the
signature ``builder(preset: str, **overrides) -> nn.Module``; it is the only code that reads a
preset, and it rejects overrides it does not know.
"""

from __future__ import annotations

from collections.abc import Callable

import torch.nn as nn

_BUILDERS: dict[str, Callable[..., nn.Module]] = {}


def register_model(name: str):
    """Decorator: register ``builder(preset, **overrides)`` under ``name``."""

    def wrap(builder: Callable[..., nn.Module]) -> Callable[..., nn.Module]:
        if name in _BUILDERS:
            raise ValueError(f"model {name!r} is registered twice")
        _BUILDERS[name] = builder
        return builder

    return wrap


def _ensure_loaded() -> None:
    # Importing the package imports every model module, which registers its builders.
    import volt3d.models  # noqa: F401


def list_models() -> list[str]:
    """Names of all registered models, sorted."""
    _ensure_loaded()
    return sorted(_BUILDERS)


def create_model(name: str, preset: str = "small", **overrides) -> nn.Module:
    """Build model ``name`` with ``preset`` ("small" or "paper") and keyword overrides."""
    _ensure_loaded()
    if name not in _BUILDERS:
        raise KeyError(f"unknown model {name!r}; registered models: {', '.join(sorted(_BUILDERS))}")
    model = _BUILDERS[name](preset, **overrides)
    # What a checkpoint needs to rebuild this exact model (see volt3d.checkpoint).
    model.volt3d_spec = {"name": name, "preset": preset, "overrides": dict(overrides)}
    return model
