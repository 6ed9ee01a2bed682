"""Training checkpoints: written atomically behind a checksum header after every epoch,
the one before kept, and a file that fails its check set aside with a warning, so that
an interrupted training resumes from the last good one (or starts over).
"""

from __future__ import annotations

import hashlib
import io
import os
import warnings
from pathlib import Path
from typing import Any

import torch

from callosum.framework.store.atomic import atomic_path


class CheckpointWarning(UserWarning):
    """A checkpoint could not be read or failed its checksum and was set aside: training
    goes on from the previous checkpoint, or starts over."""


CHECKPOINT_HEADER = b"callosum-checkpoint sha256="  # then 64 hex digits, a newline, the torch payload


def previous_checkpoint(path: Path) -> Path:
    """Where the checkpoint ``path`` replaced is kept (``checkpoint.pt.prev``)."""
    return path.with_name(path.name + ".prev")


def save_checkpoint(path: Path, payload: dict[str, Any], keep_previous: bool = False) -> None:
    """Write ``payload`` to ``path`` atomically, behind a header line holding the sha256
    of its bytes, so that a bit flipped later is found before a resume. With
    ``keep_previous`` the checkpoint it replaces stays as :func:`previous_checkpoint`, the
    one to fall back on when the latest fails its check."""
    buffer = io.BytesIO()
    torch.save(payload, buffer)
    data = buffer.getvalue()
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            fh.write(CHECKPOINT_HEADER + hashlib.sha256(data).hexdigest().encode() + b"\n")
            fh.write(data)
        if keep_previous and path.exists():
            os.replace(path, previous_checkpoint(path))  # a crash before the next rename: prev is the latest


def read_checkpoint(path: Path) -> dict[str, Any]:
    """The payload of checkpoint ``path``, verified against its checksum; ValueError
    (saying why) for a file that fails it, has none or cannot be unpickled."""
    blob = path.read_bytes()
    head, _, data = blob.partition(b"\n")
    if not head.startswith(CHECKPOINT_HEADER):
        raise ValueError("no checksum header (not a checkpoint, or one of an older callosum)")
    recorded, found = head[len(CHECKPOINT_HEADER) :].decode(errors="replace"), hashlib.sha256(data).hexdigest()
    if found != recorded:
        raise ValueError(f"checksum mismatch: sha256 {found[:12]}…, recorded {recorded[:12]}…")
    try:
        return torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)
    except Exception as exc:
        raise ValueError(str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__) from None


def load_checkpoint(path: Path) -> dict[str, Any] | None:
    """The payload of :func:`latest_checkpoint` (None when there is none)."""
    return latest_checkpoint(path)[0]


def latest_checkpoint(path: Path) -> tuple[dict[str, Any] | None, Path]:
    """The latest good checkpoint and its file: ``path``, else the one before it
    (:func:`previous_checkpoint`), each verified against its checksum; None when neither
    is there or good. A file that fails (bit-flipped, truncated, without a checksum) is
    set aside as ``NAME.corrupt`` with a warning naming it, so that training goes on
    from the last good checkpoint, or starts over, instead of trusting it or failing the
    same way on every retry."""
    bad: list[tuple[Path, str]] = []
    found: dict[str, Any] | None = None
    used = path
    for candidate in (path, previous_checkpoint(path)):
        if not candidate.exists():
            continue
        try:
            found, used = read_checkpoint(candidate), candidate
            break
        except (OSError, ValueError) as exc:
            bad.append((candidate, str(exc)))
    for candidate, reason in bad:
        aside = candidate.with_name(candidate.name + ".corrupt")
        os.replace(candidate, aside)
        then = f"training resumes from {used}" if found is not None else "training starts over"
        warnings.warn(
            f"checkpoint {candidate} is unreadable ({reason}); discarded (kept as {aside.name}), {then}",
            CheckpointWarning,
            stacklevel=3,
        )
    return found, used


def discard_checkpoint(path: Path) -> None:
    """Remove a finished training's checkpoint and the one before it."""
    path.unlink(missing_ok=True)
    previous_checkpoint(path).unlink(missing_ok=True)
