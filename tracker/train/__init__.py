"""SGDViT training: data sources and pairs, augmentation, labels, losses, schedule, the (distributed) loop.

Entry points: `followme train --config config/train/NAME.yaml [--resume CKPT]`, `python -m tracker.train`.
"""
