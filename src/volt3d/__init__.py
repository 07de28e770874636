"""volt3d: multi-view 3D object reconstruction with Transformers (VolT, VolT+, EVolT)."""

__version__ = "0.1.0"
