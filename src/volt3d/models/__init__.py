"""Models of the paper and its baselines. Importing this package registers them all."""

from volt3d.models import tokens, volt  # noqa: F401  (registers vtt; volt, evolt, volt_plus)
from volt3d.models.baselines import attsets, pix2vox, r2n2  # noqa: F401  (register the baselines)
from volt3d.models.registry import create_model, display_name, list_models, model_config, register_model

__all__ = ["create_model", "display_name", "list_models", "model_config", "register_model"]
