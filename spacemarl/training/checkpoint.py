"""Atomic checkpoints: the algorithm's state (networks, optimisers, normalisers), RNG states, counters, config."""
from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from spacemarl.errors import ConfigError
from spacemarl.utils.io import atomic_write

CHECKPOINT_NAME = "checkpoint.pt"
# RunConfig fields that may change between a run's sittings: where and how it runs and logs, its length
# (total_frames only sets the number of iterations: a run can be extended), the evaluations after
# training, and which cells a table multirun runs (seeds, methods: a rerun with more seeds resumes the
# others); everything else defines the run, and a resumed run must keep it
RESUMABLE_CHANGES = ("resume", "run_dir", "threads", "device", "logger", "collector", "budget.total_frames",
                     "budget.checkpoint_every", "budget.checkpoint_minutes", "eval_n_agents", "eval_detail",
                     "seeds", "methods")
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


def check_resume_config(saved: dict[str, Any] | None, current: dict[str, Any], path: str | Path) -> None:
    """Refuse ``resume=true`` when the run's settings (``asdict(RunConfig)``) differ from the checkpoint's:
    the restored optimiser, counters and schedules would silently keep the old ones. Fields in
    :data:`RESUMABLE_CHANGES` may differ; a field only one side has (the code gained or lost it between
    sittings) is not compared."""
    if saved is None:
        return
    old, new = _flatten(saved), _flatten(current)
    changed = [k for k in sorted(old.keys() & new.keys())
               if old[k] != new[k] and not any(k == a or k.startswith(a + ".") for a in RESUMABLE_CHANGES)]
    if changed:
        diffs = "; ".join(f"{k}={old[k]!r} there, {new[k]!r} now" for k in changed)
        raise ConfigError(f"resume=true: {path} was written by a run with other settings ({diffs}). Resume with "
                          f"the checkpoint's settings, or start a new run (resume=false, or another run directory); "
                          f"settings that may change on resume: {', '.join(RESUMABLE_CHANGES)}")


def _flatten(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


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
