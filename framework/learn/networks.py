"""Weight files, and the network class every architecture plugin subclasses (the network
contract, :class:`callosum.framework.network.Network`, re-exported here).

A weight file holds a network's state dict and what is needed to rebuild it; its bytes
depend on the weights and that description alone.
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

import torch

from callosum.framework.network import Hidden, Network
from callosum.framework.store.atomic import atomic_path

__all__ = ["Hidden", "Network", "load_weights", "save_weights"]


def save_weights(path: Path, model: Network, meta: dict[str, Any]) -> Path:
    """Write the weights and what is needed to rebuild the model (atomically). The bytes
    depend on the weights and ``meta`` alone (serialized in memory: saved to a file, torch
    names its archive after the temporary file), so equal weights give an equal sha256."""
    buffer = io.BytesIO()
    torch.save({"state": model.state_dict(), "meta": meta}, buffer)
    with atomic_path(Path(path)) as tmp:
        tmp.write_bytes(buffer.getvalue())
    return Path(path)


def load_weights(path: Path) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:
        raise ValueError(f"cannot read weights {path}: {exc}") from exc
    return blob["state"], blob["meta"]
