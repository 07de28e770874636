"""volt3d: multi-view 3D object reconstruction with Transformers (VolT, VolT+, EVolT).

``volt3d.load(CKPT)`` (default :data:`DEFAULT_MODEL`), ``volt3d.to_mesh(grid)`` and
``volt3d.save(grid_or_mesh, path)`` are the inference API (:mod:`volt3d.inference`); they are imported on
first use so that ``import volt3d`` stays light (no torch import).
"""

__version__ = "0.1.0"

# The shipped model that reconstruct, app, evaluate, analyze and volt3d.load() use unless told otherwise
# (docs/pretrained-vtt-r2n2-conv-1v.md; before 2026-12-25 evolt-small-wise); every shipped model stays
# loadable by name (volt3d.checkpoint.PRETRAINED).
DEFAULT_MODEL = "vtt-r2n2-conv-1v-small"

_LAZY = {"load": "volt3d.inference", "to_mesh": "volt3d.inference", "save": "volt3d.inference"}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'volt3d' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted([*globals(), *_LAZY])
