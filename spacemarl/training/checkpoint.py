"""Atomic checkpoints: the algorithm's state (networks, optimisers, normalisers), RNG states, counters, config."""
from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from spacemarl.errors import ConfigError
from spacemarl.utils.io import atomic_write

CHECKPOINT_NAME = "checkpoint.pt"
FORMAT_VERSION = 2  # 2: per-algorithm state under "algorithm", per-group networks


def save_checkpoint(path: str | Path, payload: dict[str, Any]) -> Path:
    """Write ``payload`` (plus a format version) atomically to ``path``."""
    payload = dict(payload, format_version=FORMAT_VERSION)
    return atomic_write(path, lambda tmp: torch.save(payload, tmp))


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """Load a checkpoint written by :func:`save_checkpoint`; clear errors for missing/foreign files."""
    p = Path(path)
    if p.is_dir():
        p = p / CHECKPOINT_NAME
    if not p.exists():
        raise ConfigError(f"checkpoint={str(path)!r} does not exist (expected a {CHECKPOINT_NAME} file or a run "
                          "directory holding one)")
    try:
        payload = torch.load(p, map_location="cpu", weights_only=False)
    except Exception as e:  # noqa: BLE001 - any unpickling failure means "not our checkpoint"
        raise ConfigError(f"checkpoint={str(p)!r} could not be read ({type(e).__name__}: {e})") from None
    if not isinstance(payload, dict) or payload.get("format_version") != FORMAT_VERSION or "algorithm" not in payload:
        raise ConfigError(f"checkpoint={str(p)!r} is not a spacemarl checkpoint (format {FORMAT_VERSION})")
    return payload


def load_weights(module: torch.nn.Module, state: dict[str, torch.Tensor], what: str, source: str) -> None:
    """load_state_dict with a clear message when shapes or keys do not fit."""
    own = module.state_dict()
    missing = sorted(set(own) - set(state))
    unexpected = sorted(set(state) - set(own))
    wrong = [f"{k}: checkpoint {tuple(state[k].shape)} vs model {tuple(v.shape)}"
             for k, v in own.items() if k in state and state[k].shape != v.shape]
    if missing or unexpected or wrong:
        detail = "; ".join(wrong[:3] + [f"missing {missing[:3]}"] * bool(missing) +
                           [f"unexpected {unexpected[:3]}"] * bool(unexpected))
        raise ConfigError(f"{what} weights in {source!r} do not fit the requested model/env: {detail}")
    module.load_state_dict(state)
