"""Run directories and checkpoints.

    RUN_DIR/
      config.yaml                       the run's configuration (reference-style keys, overrides applied)
      checkpoints/step_000001200/       one complete checkpoint per folder
        config.yaml                     a copy, so a checkpoint folder is self-contained
        model.safetensors               the live weights (policy.state_dict(); metadata: step, arch, policy config)
        ema.safetensors                 the EMA weights (absent when ema is off)
        trainer_state.pt                optimiser, scheduler, step, epoch, generator and RNG states (tensors and
                                        plain values only; read with torch.load(weights_only=True))
      metrics.csv, tensorboard/, images/

Atomicity: a checkpoint is written into a hidden temporary folder next to its final name, every file
is fsynced, then the folder is renamed into place (one atomic rename) and the parent folder is
fsynced. A process killed at any moment therefore leaves either the new complete folder or none
(plus a hidden temporary folder that the next save removes), and the latest complete checkpoint is
simply the highest `step_*` folder. Older checkpoints are pruned only after the new one exists.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path
from typing import Any, Mapping

import torch

from strnet.outputs import replace_dir

CHECKPOINTS_DIR = "checkpoints"
CONFIG_FILE = "config.yaml"
MODEL_FILE = "model.safetensors"
EMA_FILE = "ema.safetensors"
STATE_FILE = "trainer_state.pt"
STEP_PREFIX = "step_"
TEMP_PREFIX = ".tmp-"
FORMAT = "strnet-train-1"


class CheckpointNotFound(FileNotFoundError):
    pass


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return  # platforms without directory handles (Windows)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _write(path: Path, data: bytes) -> None:
    with open(path, "wb") as handle:
        handle.write(data)
        handle.flush()
        os.fsync(handle.fileno())


def _safetensors_bytes(weights: Mapping[str, torch.Tensor], metadata: Mapping[str, str]) -> bytes:
    from safetensors.torch import save

    return save({k: v.detach().cpu().contiguous() for k, v in weights.items()}, metadata=dict(metadata))


def checkpoint_name(step: int) -> str:
    return f"{STEP_PREFIX}{step:09d}"


def save_checkpoint(
    run_dir: str | Path,
    step: int,
    model_weights: Mapping[str, torch.Tensor],
    ema_weights: Mapping[str, torch.Tensor] | None,
    trainer_state: Mapping[str, Any],
    config_yaml: str,
    policy_config: Mapping[str, Any],
    keep: int = 2,
) -> Path:
    """Write checkpoint `step` of a run atomically; keep the newest `keep` checkpoints. Returns its folder."""
    import io

    root = Path(run_dir) / CHECKPOINTS_DIR
    root.mkdir(parents=True, exist_ok=True)
    for stale in root.glob(f"{TEMP_PREFIX}*"):
        shutil.rmtree(stale, ignore_errors=True)
    final = root / checkpoint_name(step)
    temp = root / f"{TEMP_PREFIX}{final.name}-{os.getpid()}"
    metadata = {"format": FORMAT, "step": str(step), "arch": str(policy_config["arch"]), "policy_config": json.dumps(dict(policy_config))}
    buffer = io.BytesIO()
    torch.save({"format": FORMAT, **trainer_state}, buffer)
    try:
        temp.mkdir()
        _write(temp / CONFIG_FILE, config_yaml.encode())
        _write(temp / MODEL_FILE, _safetensors_bytes(model_weights, {**metadata, "weights": "model"}))
        if ema_weights is not None:
            _write(temp / EMA_FILE, _safetensors_bytes(ema_weights, {**metadata, "weights": "ema"}))
        _write(temp / STATE_FILE, buffer.getvalue())
        _fsync_dir(temp)
    except OSError as error:  # a full disk names no file: name the checkpoint, and leave no partial copy
        from strnet.outputs import name_os_error

        shutil.rmtree(temp, ignore_errors=True)
        raise name_os_error(error, final, replace=True) from error
    # The same step saved again (a resumed run that stopped at its checkpoint) swaps the folders.
    replace_dir(temp, final, old=root / f"{TEMP_PREFIX}old-{final.name}-{os.getpid()}")
    _fsync_dir(root)
    for older in list_checkpoints(run_dir)[:-keep]:
        shutil.rmtree(older, ignore_errors=True)
    return final


def list_checkpoints(run_dir: str | Path) -> list[Path]:
    """Complete checkpoint folders of a run, oldest first."""
    root = Path(run_dir) / CHECKPOINTS_DIR
    if not root.is_dir():
        return []
    found = [p for p in root.iterdir() if p.is_dir() and p.name.startswith(STEP_PREFIX) and p.name[len(STEP_PREFIX):].isdigit()]
    return sorted(found, key=lambda p: int(p.name[len(STEP_PREFIX):]))


def resolve_checkpoint(path: str | Path) -> Path:
    """A run folder (-> its latest checkpoint) or a checkpoint folder -> the checkpoint folder."""
    path = Path(path)
    if (path / MODEL_FILE).is_file():
        return path
    if not path.is_dir():
        raise CheckpointNotFound(f"{path}: neither a run folder nor a checkpoint folder")
    checkpoints = list_checkpoints(path)
    if not checkpoints:
        raise CheckpointNotFound(f"{path}: no complete checkpoint in {path / CHECKPOINTS_DIR} (has the run saved one yet?)")
    return checkpoints[-1]


def read_weights(path: str | Path) -> tuple[dict[str, torch.Tensor], dict[str, str]]:
    """(state dict, metadata) of a safetensors file; a truncated or corrupt file is a ValueError naming it."""
    from strnet.models.official import read_safetensors

    path = Path(path)
    if not path.is_file():
        raise CheckpointNotFound(f"{path}: weights file not found")
    return read_safetensors(path)


def read_trainer_state(path: Path) -> dict[str, Any]:
    """The trainer state (tensors and plain values only: `torch.load(weights_only=True)`).

    Raises:
        CheckpointNotFound if it is missing; ValueError naming the file if it holds other pickled
        objects (refused: unpickling them could run code) or is truncated or corrupt.
    """
    import pickle

    if not path.is_file():
        raise CheckpointNotFound(f"{path}: missing (a checkpoint folder needs {STATE_FILE})")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as error:
        if "Weights only load failed" in str(error):
            first = next((line.strip() for line in str(error).splitlines() if "Unsupported" in line or "global" in line.lower()), "")
            raise ValueError(
                f"{path}: refused: it holds pickled Python objects, not only tensors and plain values, so it was not "
                f"written by strnet train (or was altered); loading it could run code. {first}".rstrip()
            ) from None
        raise ValueError(f"{path}: not a readable trainer state (truncated or corrupt?): {error}") from None
    except OSError:
        raise
    except Exception as error:  # torch raises many types on garbage; all mean a damaged file
        raise ValueError(f"{path}: not a readable trainer state (truncated or corrupt?): {type(error).__name__}: {error}") from None
    if not isinstance(state, dict):
        raise ValueError(f"{path}: expected a dict of trainer state, found {type(state).__name__}")
    return state


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """Everything in a checkpoint folder (or a run's latest): model, ema (or None), state, config_yaml, folder.

    Raises:
        CheckpointNotFound, or ValueError when the files of the folder disagree about the step.
    """
    folder = resolve_checkpoint(path)
    model, metadata = read_weights(folder / MODEL_FILE)
    ema = read_weights(folder / EMA_FILE)[0] if (folder / EMA_FILE).is_file() else None
    state = read_trainer_state(folder / STATE_FILE)
    if state.get("format") != FORMAT or str(state.get("step")) != metadata.get("step"):
        raise ValueError(
            f"{folder}: {STATE_FILE} (step {state.get('step')}, format {state.get('format')}) does not belong to "
            f"{MODEL_FILE} (step {metadata.get('step')}, format {metadata.get('format')})"
        )
    return {
        "folder": folder,
        "model": model,
        "ema": ema,
        "state": state,
        "metadata": metadata,
        "config_yaml": (folder / CONFIG_FILE).read_text(),
    }
