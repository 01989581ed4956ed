"""The training configuration: `TrainConfig` (a frozen dataclass, one field per option, help
text in field metadata), its JSON form, and the `predictor.train` options derived from its fields.

Kept apart from the training loop (predictor/train.py) so that the study and the benchmarks build
configs without importing the loop, and so the CLI is visibly a copy of the dataclass.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import typing
from pathlib import Path

from sim.common.seeds import MAX_SEED, SeedsAction
from sim.types import ActorType

__all__ = ["RANGES", "Range", "TrainConfig", "TrainError", "config_parser", "config_from_args",
           "load_config"]


class TrainError(ValueError):
    """Bad training input (config, data, checkpoint); the CLI prints it as one line."""


def _cli(help: str, **argparse_kw) -> dict:
    """Field metadata: the help text (and any argparse keywords, e.g. flag=, choices=) of the
    field's `predictor.train` option; `build_parser` derives the option from the field."""
    return {"help": help, "argparse": argparse_kw}


_field = dataclasses.field


@dataclasses.dataclass(frozen=True)
class Range:
    """Allowed values of a numeric TrainConfig field: lo..hi, either end open; str() reads like
    '[1, 65536]' or '(0, 1]'."""

    lo: float
    hi: float
    lo_open: bool = False
    hi_open: bool = False

    def __str__(self) -> str:
        lo, hi = (str(x) if isinstance(x, int) else f"{x:g}" for x in (self.lo, self.hi))
        return f"{'(' if self.lo_open else '['}{lo}, {hi}{')' if self.hi_open else ']'}"

    def check(self, name: str, value, tp) -> None:
        """Raise TrainError (one line naming `name` and the range) unless `value` is a number of
        the field's type `tp` (int, float, or either or None) inside the range."""
        if value is None and type(None) in typing.get_args(tp):
            return
        want = int if int in (tp, *typing.get_args(tp)) else float
        if isinstance(value, bool) or not isinstance(value, (int, float) if want is float else int):
            raise TrainError(f"{name}: must be {want.__name__} in {self}, got {value!r}")
        inside = ((self.lo < value if self.lo_open else self.lo <= value)
                  and (value < self.hi if self.hi_open else value <= self.hi))
        if not (math.isfinite(value) and inside):
            raise TrainError(f"{name}: must be in {self}, got {value!r}")


MAX_COUNT = 10**9  # iterations, samples, intervals: more is a typo
# The numeric fields' ranges; `predictor.train --help` shows each (docs/predictors.md too).
RANGES = {
    "raster_size": Range(32, 1024), "raster_min_box_px": Range(0, 50),
    "raster_min_tl_px": Range(0, 50), "iterations": Range(1, MAX_COUNT),
    "batch": Range(1, 65536), "lr": Range(0, 1, lo_open=True),
    "lr_decay": Range(0, 1, lo_open=True), "lr_decay_every": Range(1, MAX_COUNT),
    "lr_decays_per_run": Range(1, MAX_COUNT),
    "workers": Range(0, 256), "seed": Range(0, MAX_SEED), "max_samples": Range(1, MAX_COUNT),
    "val_max_samples": Range(1, MAX_COUNT), "val_every": Range(1, MAX_COUNT),
    "log_every": Range(1, MAX_COUNT), "stride": Range(1, 1000), "modes": Range(1, 64),
    "mode_loss_weight": Range(0, 100), "mode_relax": Range(0, 1, hi_open=True),
}


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Everything a run depends on; stored in run.json. Defaults = the paper's training setup.
    Each field is one `python -m predictor.train` option (its metadata holds the help)."""

    data_dir: str = _field(metadata=_cli("dataset folder of shards (sim.generate --out)",
                                         flag="--data"))
    out_dir: str = _field(metadata=_cli("run directory to create (or resume)", flag="--out"))
    actor_type: str = _field(default="pedestrian", metadata=_cli(
        "actor type to predict", choices=["pedestrian", "bicycle", "vehicle"]))
    arch: str = _field(default="fmnet", metadata=_cli("model name (predictor.models.list_models())"))
    fusion: str = _field(default="spatial", metadata=_cli("state fusion",
                                                          choices=["spatial", "concat"]))
    raster: str = _field(default="paper", metadata=_cli("raster preset (predictor.raster)"))
    raster_size: int | None = _field(default=None, metadata=_cli(
        "raster side in px (the preset's view in metres kept); not given: the preset's size "
        "(300 px)"))
    raster_min_box_px: float = _field(default=0.0, metadata=_cli(
        "actor boxes drawn at least this many px long and wide (0: true size)"))
    raster_min_tl_px: float = _field(default=0.0, metadata=_cli(
        "traffic-light markers drawn at least this many px across (0: true size)"))
    raster_cache: str | None = _field(default=None, metadata=_cli(
        "raster cache root (predictor.raster_cache): train and val samples are read from the "
        "cache of this run's shards / actor type / raster config under it, built first where "
        "missing; None: rasterize on the fly"))
    init: str | None = _field(default=None, metadata=_cli(
        "checkpoint to fine-tune from (same --arch)"))
    iterations: int = _field(default=100_000, metadata=_cli("training iterations (batches)"))
    batch: int = _field(default=64, metadata=_cli("batch size per process"))
    lr: float = _field(default=1e-4, metadata=_cli("Adam learning rate"))
    lr_decay: float = _field(default=0.9, metadata=_cli("StepLR factor"))
    lr_decay_every: int = _field(default=20_000, metadata=_cli("iterations between lr decays"))
    lr_decays_per_run: int | None = _field(default=None, metadata=_cli(
        "lr decays (x lr_decay) spread over the run: one every iterations // K iterations, "
        "overriding --lr-decay-every; not given: every --lr-decay-every iterations (the paper's "
        "20,000); the iterations may not change on --resume", metavar="K"))
    val_seeds: tuple[int, ...] = _field(default=(), metadata=_cli("e.g. '8 9' or 8,9 or 8..9"))
    test_seeds: tuple[int, ...] = _field(default=(), metadata=_cli("seeds held out for test"))
    test_scenarios: tuple[str, ...] = _field(default=(), metadata=_cli("scenarios held out whole"))
    workers: int = _field(default=2, metadata=_cli("DataLoader workers per process"))
    amp: bool = _field(default=False, metadata=_cli("mixed precision (cuda only)"))
    precision: str = _field(default="fp32", metadata=_cli(
        "training step precision: fp32, or bf16 = autocast to bfloat16 (cpu or cuda; weights, "
        "optimizer and validation stay float32; not with --amp)", choices=["fp32", "bf16"]))
    channels_last: bool = _field(default=False, metadata=_cli(
        "channels-last (NHWC) weights and rasters in the training step (same values)"))
    seed: int = _field(default=0, metadata=_cli("seed of the weights and the sample order"))
    max_samples: int | None = _field(default=None, metadata=_cli("seeded subset of train samples"))
    val_max_samples: int = _field(default=2048, metadata=_cli(
        "seeded subset of the val samples (fixed for the run)"))
    val_every: int = _field(default=1000, metadata=_cli("iterations between val+ckpt"))
    log_every: int = _field(default=50, metadata=_cli("iterations between metrics.jsonl rows"))
    stride: int = _field(default=1, metadata=_cli("frame stride of the sample index"))
    modes: int = _field(default=1, metadata=_cli(
        "trajectory modes M: 1 = the paper's head; > 1 = an MTP head (M modes + probabilities, "
        "trained on the best-matching mode plus its classification)"))
    spread: str = _field(default="none", metadata=_cli(
        "per-point spread head trained by its NLL: none, laplace (radial) or gaussian "
        "(isotropic)", choices=["none", "laplace", "gaussian"]))
    head_form: str = _field(default="paper", metadata=_cli(
        "fusion head: paper = the paper's (concat: pooled CNN output ++ state -> FC 4096 -> ReLU "
        "-> FC; spatial: state into block 3, then one FC to the outputs); legacy = FC 512 -> ReLU "
        "-> FC for both fusions (how models/fmnet_pedestrian was trained)",
        choices=["paper", "legacy"]))
    mode_loss_weight: float = _field(default=1.0, metadata=_cli(
        "weight of the mode classification term of the MTP loss (modes > 1)"))
    mode_relax: float = _field(default=0.05, metadata=_cli(
        "relaxed winner-takes-all of the MTP loss: this share of the regression goes to the "
        "modes that did not match, so none stays unused (modes > 1; 0 = plain MTP)"))

    def __post_init__(self):
        try:
            ActorType.from_label(self.actor_type)
        except ValueError as e:
            raise TrainError(f"actor_type: {e}") from None
        if self.fusion not in ("spatial", "concat"):
            raise TrainError(f"fusion: {self.fusion!r} (valid: spatial, concat)")
        hints = typing.get_type_hints(type(self))
        for name, bounds in RANGES.items():
            bounds.check(name, getattr(self, name), hints[name])
        if self.spread not in ("none", "laplace", "gaussian"):
            raise TrainError(f"spread: {self.spread!r} (valid: none, laplace, gaussian)")
        if self.head_form not in ("paper", "legacy"):
            raise TrainError(f"head_form: {self.head_form!r} (valid: paper, legacy)")
        if self.precision not in ("fp32", "bf16"):
            raise TrainError(f"precision: {self.precision!r} (valid: fp32, bf16)")
        if self.precision == "bf16" and self.amp:
            raise TrainError("precision: bf16 and amp (float16) exclude each other; pick one")
        if self.lr_decays_per_run is not None and self.lr_decays_per_run > self.iterations:
            raise TrainError(f"lr_decays_per_run: {self.lr_decays_per_run} decays do not fit "
                             f"in {self.iterations} iterations")

    def as_json(self) -> dict:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(self).items()}

    @classmethod
    def from_json(cls, doc: dict) -> "TrainConfig":
        """The config `as_json` wrote (lists back to tuples). Raises TrainError for a key that is
        not a field, a missing data_dir / out_dir, or a value __post_init__ refuses."""
        if not isinstance(doc, dict):
            raise TrainError(f"a TrainConfig JSON must be an object, got {type(doc).__name__}")
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(doc) - names)
        if unknown:
            raise TrainError(f"unknown TrainConfig field(s) {unknown} (valid: {sorted(names)})")
        try:
            return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in doc.items()})
        except TypeError as e:
            raise TrainError(f"TrainConfig: {e}") from None


# ----------------------------------------------------------------------------- CLI

def _field_option(p: argparse.ArgumentParser, f: dataclasses.Field, typ, base) -> None:
    """Add the option of TrainConfig field `f` (annotation `typ`); `base` gives the default
    (None: the field's default, and a field without one is a required option)."""
    kw = dict(f.metadata["argparse"])
    flag = kw.pop("flag", "--" + f.name.replace("_", "-"))
    if typ is not bool and "choices" not in kw:
        kw.setdefault("metavar", flag[2:].upper().replace("-", "_"))
    default = getattr(base, f.name) if base is not None else f.default
    if default is dataclasses.MISSING:
        kw["required"] = True
    else:
        kw["default"] = default
    args = typing.get_args(typ)
    if typ is bool:
        kw["action"] = "store_true"
    elif typing.get_origin(typ) is tuple and args[0] is int:
        kw.update(nargs="*", action=SeedsAction)
    elif typing.get_origin(typ) is tuple:
        kw.update(nargs="*", type=args[0])
    else:
        kw["type"] = next((a for a in args if a is not type(None)), typ)
    bounds = f", in {RANGES[f.name]}" if f.name in RANGES else ""
    p.add_argument(flag, dest=f.name, help=f.metadata["help"] + bounds, **kw)


def config_parser(base: TrainConfig | None = None, *, prog: str = "python -m predictor.train",
                  description: str | None = None) -> argparse.ArgumentParser:
    """The training CLI: one option per TrainConfig field (defaults from `base`, e.g. a --config
    file, else the field defaults), then the options of the run itself."""
    p = argparse.ArgumentParser(prog=prog, description=description,
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    hints = typing.get_type_hints(TrainConfig)
    for f in dataclasses.fields(TrainConfig):
        _field_option(p, f, hints[f.name], base)
    p.add_argument("--config", type=Path, default=None,
                   help="TrainConfig JSON (run.json's 'config'); options given as well override it")
    p.add_argument("--resume", action="store_true", help="continue exactly from OUT/last.pt")
    p.add_argument("--overwrite", action="store_true",
                   help="replace the run already in OUT (without it, and without --resume, an "
                        "existing run is refused)")
    p.add_argument("--device", default=None, choices=["cpu", "cuda"], help="default: cuda if available")
    p.add_argument("--no-progress", action="store_true", help="no tqdm bar")
    return p


def config_from_args(a: argparse.Namespace) -> TrainConfig:
    """The TrainConfig of parsed options (every field is one option)."""
    return TrainConfig(**{f.name: tuple(v) if isinstance(v := getattr(a, f.name), list) else v
                          for f in dataclasses.fields(TrainConfig)})


def load_config(path: Path) -> TrainConfig:
    """TrainConfig from a JSON file (`as_json`); raises TrainError naming the file."""
    try:
        doc = json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise TrainError(f"--config {path}: {e}") from None
    try:
        return TrainConfig.from_json(doc)
    except TrainError as e:
        raise TrainError(f"--config {path}: {e}") from None
