"""Checkpoints of `MotionModel`s: config + weights (+ optimizer state), written atomically and read
back with `torch.load(weights_only=True)`.

File layout (a dict saved with torch.save):
    format: "vru-harness-checkpoint/1"
    config: model.config() (arch, fusion, in_channels, state_dim, horizon, input_size, and the
            head: modes, spread; a checkpoint written before heads existed has neither key and
            loads as the unimodal head, modes 1, spread "none"); `head_of(config)` reads it;
            head_form ("paper" | "legacy"; a checkpoint written before head forms existed has no
            key and was trained with the legacy head: `head_form_of(config)`, and
            `load_checkpoint` rebuilds it so)
    state_dict: model.state_dict()
    optimizer: optimizer.state_dict() or None
    git_rev: `git_revision()` of the source tree at save time ('' if unavailable)
    extra: caller's dict of plain values (ints, floats, strings, lists, dicts, tensors)
"""

from __future__ import annotations

import dataclasses
import os
import pickle
import subprocess
import zipfile
from pathlib import Path

import torch
from torch import nn

from predictor.models.registry import build_model
from sim.common.outputs import atomic_path

__all__ = ["FORMAT", "CheckpointError", "LoadedCheckpoint", "git_revision", "save_checkpoint",
           "load_checkpoint", "head_of", "head_form_of", "LEGACY_HEAD_FORM"]

FORMAT = "vru-harness-checkpoint/1"
LEGACY_HEAD_FORM = "legacy"  # the head form of a checkpoint config without a "head_form" key


class CheckpointError(ValueError):
    """A checkpoint is missing, unreadable, malformed or of an unexpected architecture."""


@dataclasses.dataclass(frozen=True)
class LoadedCheckpoint:
    """model: the rebuilt MotionModel (eval mode, on `map_location`); config: its build_model kwargs;
    optimizer_state: the saved optimizer state_dict or None; git_rev: str; extra: dict."""

    model: nn.Module
    config: dict
    optimizer_state: dict | None
    git_rev: str
    extra: dict


def head_of(config: dict) -> tuple[int, str]:
    """(modes, spread) of a checkpoint's model config: (1, "none") for the paper's head and for
    checkpoints written before multimodal heads existed."""
    return int(config.get("modes", 1)), str(config.get("spread", "none"))


def head_form_of(config: dict) -> str:
    """The head form of a checkpoint's model config: its "head_form", or "legacy" for a
    checkpoint written before head forms existed (those were all trained with the legacy head)."""
    return str(config.get("head_form", LEGACY_HEAD_FORM))


def git_revision(cwd: str | os.PathLike | None = None) -> str:
    """The commit of the source tree: its full hash, with "-dirty" appended when tracked files
    have uncommitted changes; '' if git or a repository is missing. `cwd` defaults to this
    package's directory. The one provenance string of checkpoints and run.json files."""
    cwd = Path(__file__).resolve().parent if cwd is None else Path(cwd)
    try:
        out = subprocess.run(["git", "describe", "--always", "--dirty", "--abbrev=40", "--exclude", "*"],
                             cwd=cwd, capture_output=True, text=True, timeout=10, check=False)
    except (OSError, subprocess.SubprocessError):
        return ""
    return out.stdout.strip() if out.returncode == 0 else ""


_PLAIN = (str, int, float, bool, type(None), torch.Tensor)


def _check_plain(value, where: str) -> None:
    """Raise CheckpointError unless `value` is made of types torch.load(weights_only=True) reads."""
    if isinstance(value, dict):
        for k, v in value.items():
            if not isinstance(k, (str, int)):
                raise CheckpointError(f"{where}: key {k!r} must be a str or int")
            _check_plain(v, f"{where}[{k!r}]")
    elif isinstance(value, (list, tuple)):
        for i, v in enumerate(value):
            _check_plain(v, f"{where}[{i}]")
    elif not isinstance(value, _PLAIN):
        raise CheckpointError(f"{where}: {type(value).__name__} is not a plain value (use int/float/str/list/dict/tensor)")


def save_checkpoint(
    path: str | os.PathLike,
    model: nn.Module,
    optimizer: torch.optim.Optimizer | None = None,
    extra: dict | None = None,
) -> Path:
    """Write `model` (which must have `config()`) to `path` atomically (temp file + rename).

    `extra` must hold plain values only (str, int, float, bool, None, tensors, lists, dicts) so that
    `torch.load(weights_only=True)` reads it back. Returns the path. Raises CheckpointError if the
    model has no config(), `extra` holds another type, or the file can't be written.
    """
    path = Path(path)
    _check_plain(dict(extra or {}), f"{path}: extra")
    if not callable(getattr(model, "config", None)):
        raise CheckpointError(f"{path}: model {type(model).__name__} has no config(); build it with build_model")
    payload = {
        "format": FORMAT,
        "config": dict(model.config()),
        "state_dict": model.state_dict(),
        "optimizer": optimizer.state_dict() if optimizer is not None else None,
        "git_rev": git_revision(),
        "extra": dict(extra or {}),
    }
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with atomic_path(path) as tmp:  # synced, renamed, mode as the umask gives
            torch.save(payload, tmp)
    except OSError as e:
        raise CheckpointError(f"{path}: cannot write checkpoint ({e.strerror or e})") from e
    return path


def _read_payload(path: Path, map_location) -> dict:
    if not path.is_file():
        raise CheckpointError(f"{path}: checkpoint file not found")
    try:
        payload = torch.load(path, map_location=map_location, weights_only=True)
    except (RuntimeError, OSError, EOFError, pickle.UnpicklingError, zipfile.BadZipFile, ValueError) as e:
        raise CheckpointError(f"{path}: not a readable checkpoint ({type(e).__name__})") from e
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not a {FORMAT} checkpoint")
    for key in ("config", "state_dict"):
        if not isinstance(payload.get(key), dict):
            raise CheckpointError(f"{path}: checkpoint field {key!r} is missing or malformed")
    return payload


def load_checkpoint(
    path: str | os.PathLike, *, expect_arch: str | None = None, map_location: str | torch.device = "cpu"
) -> LoadedCheckpoint:
    """Read a checkpoint and rebuild its model with `build_model(**config)`; a config without
    "head_form" (older checkpoints) is rebuilt as the legacy head and returned with the key set.

    Raises CheckpointError (one line naming the file) if the file is missing, corrupt, not a
    checkpoint, of another arch than `expect_arch`, or its weights don't fit the rebuilt model.
    """
    path = Path(path)
    payload = _read_payload(path, map_location)
    config = {**payload["config"], "head_form": head_form_of(payload["config"])}
    arch = config.get("arch")
    if expect_arch is not None and arch != expect_arch:
        raise CheckpointError(f"{path}: checkpoint is arch {arch!r}, expected {expect_arch!r}")
    try:
        model = build_model(**config)
        model.load_state_dict(payload["state_dict"], strict=True)
    except (TypeError, ValueError, RuntimeError) as e:
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise CheckpointError(f"{path}: cannot rebuild model from checkpoint config {config}: {first}") from e
    model.to(map_location).eval()
    return LoadedCheckpoint(
        model=model,
        config=dict(config),
        optimizer_state=payload.get("optimizer"),
        git_rev=str(payload.get("git_rev", "")),
        extra=dict(payload.get("extra") or {}),
    )


def export_checkpoint(src, dst) -> Path:
    """Copy checkpoint `src` to `dst` without optimizer and resume state (for shipping): the
    model config, weights and git revision stay. Raises CheckpointError for a bad `src`."""
    src, dst = Path(src), Path(dst)
    try:
        ckpt = torch.load(src, map_location="cpu", weights_only=True)
    except Exception as e:  # torch raises assorted errors on bad files
        raise CheckpointError(f"{src}: cannot read checkpoint ({type(e).__name__})") from None
    extra = ckpt.get("extra") or {}
    ckpt["optimizer"] = None
    ckpt["extra"] = {"config": extra.get("config"), "exported_from": src.name}
    with atomic_path(dst) as tmp:
        torch.save(ckpt, tmp)
    return dst
