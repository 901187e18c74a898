"""The SGDViT network (ICRA 2023), one module per paper block, plus its config and CPU capability checks.

Entry points: `build_sgdvit(variant, **overrides)`, `SGDViT.template_features`, `SGDViT.track_features`.
"""
from __future__ import annotations

from tracker.model.config import ModelConfigError, SGDViTConfig, make_config
from tracker.model.cpu import bf16_supported
from tracker.model.sgdvit import ARCHITECTURE, SGDViT, TemplateFeatures, build_sgdvit

__all__ = ["ARCHITECTURE", "ModelConfigError", "SGDViT", "SGDViTConfig", "TemplateFeatures",
           "bf16_supported", "build_sgdvit", "make_config"]
