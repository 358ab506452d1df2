"""Checkpoints: atomic writes (temp file + ``os.replace``) of everything a run needs to resume.

Contents (a dict, ``format = "cosim-fmeac-1"``): the algorithm config and problem spec, the env config,
the model weights and optimizer states (:meth:`~cosim.fmeac.eac.EAC.training_state`), the RNG states
(torch, numpy, the trainer's), step/episode/update counters, the feature-model weights hash (PAN), and
free-form ``meta`` (the command, seed, map set, steps that made it).
"""

from __future__ import annotations

import io
import os
import tempfile
from pathlib import Path
from typing import Any

import torch

from cosim.errors import CosimError

FORMAT = "cosim-fmeac-1"


def atomic_torch_save(obj: Any, path: str | Path) -> None:
    """``torch.save`` to a temp file in the same folder, fsync, then ``os.replace`` (never a torn file)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name + ".", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            torch.save(obj, f)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)  # mkstemp makes 0600; checkpoints are shared files
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def save_checkpoint(path: str | Path, payload: dict[str, Any]) -> None:
    atomic_torch_save({"format": FORMAT, **payload}, path)


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """Read a checkpoint; a missing or foreign file is a :class:`CosimError`."""
    p = Path(path)
    if not p.is_file():
        raise CosimError(f"checkpoint not found: {p}")
    try:
        ck = torch.load(io.BytesIO(p.read_bytes()), map_location="cpu", weights_only=False)
    except Exception as exc:  # noqa: BLE001 - any unpickling failure means a bad file
        raise CosimError(f"cannot read checkpoint: {exc}", file=p) from None
    if not isinstance(ck, dict) or ck.get("format") != FORMAT:
        raise CosimError("not a cosim FM-EAC checkpoint", file=p)
    return ck
