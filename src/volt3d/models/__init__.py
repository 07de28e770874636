"""Models of the paper and its baselines. Importing this package registers them all."""

from volt3d.models.registry import create_model, list_models, register_model

__all__ = ["create_model", "list_models", "register_model"]
