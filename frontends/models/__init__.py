"""The frontends' torch networks and their shipped weights (``*.pt``, made by
``python -m frontends.train TARGET``)."""

from __future__ import annotations

from pathlib import Path
from typing import Any


def read_checkpoint(path: str, network: str, target: str, fallback: str) -> dict[str, Any]:
    """The saved weights at ``path`` (a ``torch.save`` dict, tensors only), or a
    FileNotFoundError that says how to make them (``target`` of ``frontends.train``) and which
    setting (``fallback``) avoids the network."""
    import torch

    if not Path(path).is_file():
        raise FileNotFoundError(
            f"{network} weights {path} not found: train them with "
            f"`python -m frontends.train {target}` or set {fallback}"
        )
    return torch.load(path, map_location="cpu", weights_only=True)
