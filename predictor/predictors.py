"""Predictors by name: `make_predictor("cv")`, `make_predictors(["ukf", "fmnet=runs/x"])`.

A spec string is parsed once into a frozen `PredictorSpec(label, name, arg)`:

    [LABEL@]NAME[=ARG]        "cv", "fmnet=runs/x", "uni@fmnet=runs/a", "mine@my_preds:make=1"

NAME is a row of `FACTORIES` below (or a name added with `register_predictor`), or an external
"MODULE:FACTORY". ARG is the PATH after '=' (None for a bare name); for a built-in it must exist.
LABEL keys the predictor in tables, run ids and recordings: letters, digits, '_' and '-' (it names
files), never the name of another predictor ("ukf@cv" would put cv's numbers in ukf's rows); the
label of a spec without one is its NAME. The '@' counts as a prefix only before the first '=', so
a PATH / ARG may hold '@'.

Every factory has the signature `factory(arg: str | None) -> Predictor`; those that need a path
call `require_path`, those that take none `reject_arg` (both raise `PredictorSpecError`). The
built-in modules are imported on first use, so importing this module stays cheap (torch is heavy).

External predictors: "MODULE:FACTORY[=ARG]" imports MODULE (installed, or on PYTHONPATH / the
current directory) and calls FACTORY(ARG or None), which must return a `sim.types.Predictor`; ARG
is passed as the string it is (no path check); the label is "MODULE:FACTORY" unless one is given.
A module that does not import, a missing or non-callable factory and a factory that does not
return a Predictor each raise a one-line PredictorSpecError (docs/predictors.md).

The "oracle" answers from the ground truth: `make_predictors(specs, truth=SOURCE)` returns it
bound to SOURCE (a `predictor.baselines.oracle.FutureSource`); without a truth it comes back
unbound, for a caller that builds before it reads the truth (`metrics.evaluate` and
`metrics.replay` bind it per shard with `bind_truth`). The rate a predictor wants to be called at
is its `predict_hz` attribute
(`predict_hz_of`; DEFAULT_PREDICT_HZ, every 0.1 s tick, when it sets none).
"""

from __future__ import annotations

import dataclasses
import importlib
import re
from pathlib import Path
from typing import Callable, Protocol, runtime_checkable

from sim.common.errors import describe
from sim.types import Predictor

__all__ = [
    "FACTORIES",
    "DEFAULT_PREDICT_HZ",
    "PredictorSpec",
    "NeedsTruth",
    "PredictorSpecError",
    "register_predictor",
    "list_predictors",
    "make_predictor",
    "make_predictors",
    "bind_truth",
    "spec_label",
    "predict_hz_of",
    "require_path",
    "reject_arg",
]

Factory = Callable[[str | None], Predictor]

# name -> (module, factory function): every built-in predictor, imported on first use.
FACTORIES: dict[str, tuple[str, str]] = {
    "cv": ("predictor.baselines.cv", "make_cv"),  # constant velocity
    "ukf": ("predictor.baselines.ukf_rollout", "make_ukf"),  # UKF (CTRA) rollout
    "oracle": ("predictor.baselines.oracle", "make_oracle"),  # the ground truth (bound by truth=)
    "degraded_oracle": ("predictor.baselines.degraded_oracle", "make_degraded_oracle"),  # =KIND:V
    "social_lstm": ("predictor.baselines.social_lstm.predictor", "predictor_from_spec"),  # =RUN
    "fmnet": ("predictor.fmnet_predictor", "make_raster_net"),  # any raster CNN: fmnet=RUN|CKPT|DIR
    "fmnet_onnx": ("predictor.fmnet_predictor", "make_raster_net_onnx"),  # the same on onnxruntime
}

DEFAULT_PREDICT_HZ = 10.0  # Hz; every tick of the 10 Hz simulation
ARG_NOT_PATH = frozenset({"degraded_oracle"})  # built-ins whose ARG is not a path (not checked)

_LABEL = re.compile(r"[A-Za-z0-9_-]+")
_REGISTERED: dict[str, Factory] = {}  # names added at run time (`register_predictor`)


@runtime_checkable
class NeedsTruth(Protocol):
    """A predictor that answers from the ground truth (the oracle): `with_truth(source)` returns
    a copy bound to `source`, a `predictor.baselines.oracle.FutureSource`."""

    def with_truth(self, source) -> Predictor: ...


class PredictorSpecError(ValueError):
    """A predictor spec names an unknown predictor, lacks a required PATH or names a missing one."""


@dataclasses.dataclass(frozen=True)
class PredictorSpec:
    """One parsed spec: label (key in tables, run ids and recordings), name (a factory name or
    "MODULE:FACTORY"), arg (the PATH / ARG after '=', None for none), text (the spec as given)."""

    label: str
    name: str
    arg: str | None
    text: str

    @property
    def is_external(self) -> bool:
        """True for a "MODULE:FACTORY" spec (a user's own predictor)."""
        return ":" in self.name

    @classmethod
    def parse(cls, text) -> "PredictorSpec":
        """Parse "[LABEL@]NAME[=ARG]" (module docstring). Raises PredictorSpecError (one line,
        naming the spec) for an empty NAME or ARG, a LABEL that is empty or holds anything but
        letters, digits, '_' and '-', nothing after the '@', and a second LABEL@ prefix."""
        if isinstance(text, PredictorSpec):
            return text
        spec = str(text)
        rest, label = spec.strip(), None
        if "@" in rest.partition("=")[0]:
            label, _, rest = (s.strip() for s in rest.partition("@"))
            if not _LABEL.fullmatch(label):
                raise PredictorSpecError(f"predictor spec {spec!r}: label {label!r} must be "
                                         f"letters, digits, '_' and '-' only (LABEL@SPEC)")
            if not rest:
                raise PredictorSpecError(f"predictor spec {spec!r}: no predictor after '{label}@'")
            if "@" in rest.partition("=")[0]:
                raise PredictorSpecError(f"predictor spec {spec!r}: one LABEL@ prefix only")
        name, sep, arg = rest.partition("=")
        name = name.strip()
        if not name:
            raise PredictorSpecError(f"empty predictor spec {spec!r} (expected NAME or NAME=PATH)")
        if sep and not arg.strip():
            raise PredictorSpecError(f"predictor spec {spec!r}: empty PATH after '='")
        return cls(label or name, name, arg.strip() if sep else None, spec.strip())


def register_predictor(name: str) -> Callable[[Factory], Factory]:
    """Decorator adding `factory(arg: str | None) -> Predictor` under `name` at run time (tests,
    a plugin); the built-ins are the `FACTORIES` table. Raises ValueError if `name` is empty,
    contains '=', '@' or ':' or is already a predictor's name."""
    if not name or any(c in name for c in "=@:"):
        raise ValueError(f"invalid predictor name {name!r}")

    def decorate(factory: Factory) -> Factory:
        if name in FACTORIES or name in _REGISTERED:
            raise ValueError(f"predictor {name!r} is already registered")
        _REGISTERED[name] = factory
        return factory

    return decorate


def list_predictors() -> list[str]:
    """Sorted names of all predictors (the built-ins and those registered at run time)."""
    return sorted({*FACTORIES, *_REGISTERED})


def _factory(name: str) -> Factory:
    if name in _REGISTERED:
        return _REGISTERED[name]
    if name not in FACTORIES:
        raise PredictorSpecError(f"unknown predictor {name!r} (valid: {', '.join(list_predictors())})")
    module, function = FACTORIES[name]
    return getattr(importlib.import_module(module), function)


def make_predictor(spec) -> Predictor:
    """Build one predictor from a spec string or `PredictorSpec` (the label is the caller's key).

    Raises PredictorSpecError (one line) for an unknown name (listing the valid ones), a PATH that
    does not exist, a PATH missing / given where the predictor needs one / none, and for an
    external spec whose module does not import, whose factory is missing, or whose factory does
    not return a Predictor.
    """
    spec = PredictorSpec.parse(spec)
    if spec.is_external:
        return _make_external(spec.name, spec.arg)
    factory = _factory(spec.name)
    if spec.arg is not None and spec.name not in ARG_NOT_PATH and not Path(spec.arg).exists():
        raise PredictorSpecError(f"predictor {spec.name!r}: path {spec.arg!r} does not exist")
    return factory(spec.arg)


def _make_external(name: str, arg: str | None) -> Predictor:
    """Import MODULE of "MODULE:FACTORY", call FACTORY(arg) and check it returned a Predictor."""
    module_name, _, factory_name = name.partition(":")
    if not module_name or not factory_name or ":" in factory_name:
        raise PredictorSpecError(f"predictor spec {name!r}: expected MODULE:FACTORY[=ARG]")
    try:
        module = importlib.import_module(module_name)
    except Exception as e:  # ImportError, SyntaxError, or whatever the module raises
        raise PredictorSpecError(f"predictor {name!r}: module {module_name!r} does not import "
                                 f"({describe(e)})") from None
    factory = getattr(module, factory_name, None)
    if not callable(factory):
        what = "is missing" if factory is None else f"is a {type(factory).__name__}, not callable"
        raise PredictorSpecError(f"predictor {name!r}: {module_name}.{factory_name} {what}")
    predictor = factory(arg)
    if not isinstance(predictor, Predictor):
        raise PredictorSpecError(
            f"predictor {name!r}: {factory_name}({arg!r}) returned a {type(predictor).__name__}, "
            f"not a Predictor (needs a `name` and a `predict(context, actor_ids)` method)")
    return predictor


def spec_label(spec) -> str:
    """The label of a spec in tables, run ids and recordings (`PredictorSpec.parse(spec).label`):
    "fmnet=runs/x" -> "fmnet", "uni@fmnet=runs/x" -> "uni". Raises PredictorSpecError."""
    return PredictorSpec.parse(spec).label


def make_predictors(specs, truth=None) -> dict[str, Predictor]:
    """{label: predictor} for the specs (strings or PredictorSpecs), in their order; every oracle
    bound to `truth` (a `predictor.baselines.oracle.FutureSource`) when one is given.

    Raises PredictorSpecError (one line) for a label given twice and for a LABEL@ that is the
    name of another predictor (both checked before anything is built), for what `make_predictor`
    rejects, and for a predictor that fails to load (e.g. a checkpoint of the wrong kind): then
    the message is "SPEC: ErrorType: message".
    """
    parsed: dict[str, PredictorSpec] = {}
    for spec in map(PredictorSpec.parse, specs):
        if spec.label in parsed:
            raise PredictorSpecError(
                f"predictor {spec.label!r} given more than once ({parsed[spec.label].text!r}, "
                f"{spec.text!r}): tables, run ids and recordings are keyed by the label; give "
                f"each its own as LABEL@SPEC (e.g. a@{spec.text})")
        if spec.label != spec.name and spec.label in list_predictors():
            raise PredictorSpecError(f"predictor spec {spec.text!r}: label {spec.label!r} is the "
                                     f"name of another predictor; choose another LABEL")
        parsed[spec.label] = spec
    built = {label: _build(spec) for label, spec in parsed.items()}
    return built if truth is None else bind_truth(built, truth)


def bind_truth(predictors: dict, source) -> dict:
    """{label: predictor} with every predictor that answers from the truth (`NeedsTruth`: the
    oracle) bound to `source`, a `predictor.baselines.oracle.FutureSource`; the others unchanged."""
    return {label: p.with_truth(source) if isinstance(p, NeedsTruth) else p
            for label, p in predictors.items()}


def _build(spec: PredictorSpec) -> Predictor:
    try:
        return make_predictor(spec)
    except PredictorSpecError:
        raise
    except Exception as e:  # a checkpoint of the wrong kind, unreadable run.json, ...
        raise PredictorSpecError(f"{spec.text}: {describe(e)}") from e


def predict_hz_of(predictor: Predictor) -> float:
    """The rate (Hz) a predictor wants to be called at: its `predict_hz` attribute, or
    DEFAULT_PREDICT_HZ when it sets none."""
    return float(getattr(predictor, "predict_hz", DEFAULT_PREDICT_HZ))


def require_path(name: str, arg: str | None) -> Path:
    """The PATH of a spec for a predictor that needs one; raises PredictorSpecError if absent."""
    if arg is None:
        raise PredictorSpecError(f"predictor {name!r} needs a path: use {name}=PATH")
    path = Path(arg)
    if not path.exists():
        raise PredictorSpecError(f"predictor {name!r}: path {arg!r} does not exist")
    return path


def reject_arg(name: str, arg: str | None) -> None:
    """Raise PredictorSpecError if a spec gave a PATH to a predictor that takes none."""
    if arg is not None:
        raise PredictorSpecError(f"predictor {name!r} takes no path (got {name}={arg})")
