"""Shard identity and integrity: what a shard was made from, and whether its files are intact.

A shard's `meta.json` holds
- ``identity``: a canonical dict of everything that determines the shard's bytes (the scenario
  spec after defaults with the net file replaced by its sha256, seed, duration, tracker settings,
  time step, backend, package / SUMO / library versions), built by `shard_identity`;
- ``key``: sha256 hex of the canonical JSON of ``identity`` (`content_key`);
- ``files``: {file name: sha256 hex} of map.parquet, tracks.parquet and signals.parquet.

`check_shard(folder, identity)` compares a shard on disk with the identity a job would give it:
``absent`` (nothing there), ``present`` (same key, every checksum verifies: reuse it),
``different`` (another key: `ShardCheck.detail` names the fields that differ), ``corrupt`` (a
file missing, unreadable or failing its checksum: remake it), ``unkeyed`` (a shard written before
shard identity existed, without ``key``: it cannot be told apart from a stale one, so it is
treated like ``different``; ``--overwrite`` remakes it). docs/dataset.md says the same.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from pathlib import Path

from sim.dataset.schema import SHARD_FILES

__all__ = ["CHECKED_FILES", "IDENTITY_VERSION", "ShardCheck", "check_shard", "content_key",
           "file_sha256", "file_checksums", "identity_diff", "shard_identity", "stamp_shard"]

IDENTITY_VERSION = 1  # bump when the identity's layout changes
CHECKED_FILES = tuple(f for f in SHARD_FILES if f != "meta.json")  # meta.json holds the sums


def _canonical(value):
    """JSON-ready form with sorted keys; floats must be finite (a NaN never equals itself)."""
    if isinstance(value, dict):
        return {str(k): _canonical(v) for k, v in sorted(value.items(), key=lambda kv: str(kv[0]))}
    if isinstance(value, (list, tuple)):
        return [_canonical(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        raise ValueError(f"identity value must be finite, got {value!r}")
    if isinstance(value, Path):
        return str(value)
    return value


def shard_identity(*, backend: str, seed: int, duration_s: float | None, dt_s: float,
                   versions: dict, scenario: dict | None = None, env_id: str = "",
                   net_sha256: str = "", tracker: dict | None = None) -> dict:
    """The canonical identity dict of one shard (see the module docstring).

    `scenario` is `Scenario.to_dict()` (SUMO backend; its `network.net_file` is dropped in favour
    of `net_sha256`, so moving a net file does not change the key), `env_id` the highway-env id
    (highway backend), `tracker` the TrackerConfig as a dict, `duration_s` the simulated seconds
    (None = the backend's default, highway-env only). Raises ValueError on a non-finite number.
    """
    spec = None
    if scenario is not None:
        spec = json.loads(json.dumps(scenario, default=str))
        spec.get("network", {}).pop("net_file", None)
        spec.pop("description", None)  # free text: does not change a byte of the shard
    return _canonical({
        "identity_version": IDENTITY_VERSION, "backend": backend, "seed": int(seed),
        "duration_s": None if duration_s is None else float(duration_s), "dt_s": float(dt_s),
        "scenario": spec, "env_id": env_id, "net_sha256": net_sha256,
        "tracker": tracker or {}, "versions": dict(versions)})


def content_key(identity: dict) -> str:
    """sha256 hex of the identity's canonical JSON (sorted keys, no whitespace)."""
    text = json.dumps(_canonical(identity), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def identity_diff(old: dict, new: dict, prefix: str = "") -> list[str]:
    """Dotted fields where two identities differ, as 'field: old -> new' (sorted)."""
    out = []
    for k in sorted(set(old) | set(new)):
        where = f"{prefix}.{k}" if prefix else k
        a, b = old.get(k, "<absent>"), new.get(k, "<absent>")
        if isinstance(a, dict) and isinstance(b, dict):
            out += identity_diff(a, b, where)
        elif a != b:
            out.append(f"{where}: {json.dumps(a)} -> {json.dumps(b)}")
    return out


def file_sha256(path: Path) -> str:
    """sha256 hex of a file's bytes (read in 1 MiB blocks)."""
    h = hashlib.sha256()
    with Path(path).open("rb") as f:
        while block := f.read(1 << 20):
            h.update(block)
    return h.hexdigest()


def file_checksums(folder: Path) -> dict[str, str]:
    """{name: sha256} of the checked files (CHECKED_FILES) of a shard folder."""
    return {name: file_sha256(Path(folder) / name) for name in CHECKED_FILES}


@dataclasses.dataclass(frozen=True)
class ShardCheck:
    """Outcome of `check_shard`: state is one of absent, present, different, corrupt, unkeyed;
    detail is one human-readable clause (empty for absent / present)."""

    state: str
    detail: str = ""


def _read_meta(folder: Path) -> dict:
    meta = json.loads((folder / "meta.json").read_text())
    if not isinstance(meta, dict):
        raise ValueError("not a JSON object")
    return meta


def check_shard(folder: Path, identity: dict, *, verify: bool = True) -> ShardCheck:
    """Compare the shard folder with the identity a job would give it (see the module
    docstring). `verify=False` skips the checksums (a quick look before any work)."""
    folder = Path(folder)
    if not folder.exists():
        return ShardCheck("absent")
    if not folder.is_dir():
        return ShardCheck("corrupt", f"{folder}: not a folder")
    if not (folder / "meta.json").is_file():
        return ShardCheck("corrupt", f"{folder / 'meta.json'}: missing")
    try:
        meta = _read_meta(folder)
    except (OSError, ValueError) as e:
        return ShardCheck("corrupt", f"{folder / 'meta.json'}: unreadable ({e})")
    if "key" not in meta or not isinstance(meta.get("identity"), dict):
        return ShardCheck("unkeyed", f"{folder}: made before shard identity (no key in "
                                     "meta.json), so it may be stale")
    if meta["key"] != content_key(identity):
        diff = identity_diff(meta["identity"], identity)
        shown = "; ".join(diff[:4]) + (f"; and {len(diff) - 4} more" if len(diff) > 4 else "")
        return ShardCheck("different", f"{folder}: made with other settings ({shown or 'key'})")
    sums = meta.get("files")
    if not isinstance(sums, dict) or set(CHECKED_FILES) - set(sums):
        return ShardCheck("corrupt", f"{folder / 'meta.json'}: no checksums of "
                                     f"{', '.join(CHECKED_FILES)} (unverifiable)")
    for name in CHECKED_FILES:
        path = folder / name
        if not path.is_file():
            return ShardCheck("corrupt", f"{path}: missing")
        if verify and file_sha256(path) != sums[name]:
            return ShardCheck("corrupt", f"{path}: checksum mismatch (file changed or damaged)")
    return ShardCheck("present")


def stamp_shard(folder: Path, identity: dict) -> None:
    """Write `identity`, its key and the file checksums into the (staged, not yet published)
    shard folder's meta.json. Checksums a writer already recorded must match the files; raises
    ValueError otherwise."""
    meta_path = Path(folder) / "meta.json"
    meta = _read_meta(Path(folder))
    sums = file_checksums(folder)
    if meta.get("files") not in (None, sums):
        raise ValueError(f"{folder}: the writer's checksums do not match the files it wrote")
    meta.update(identity=identity, key=content_key(identity), files=sums)
    meta_path.write_text(json.dumps(meta, indent=2, sort_keys=True) + "\n")
