"""Predictors by name: `make_predictor("cv")`, `make_predictor("social_lstm=runs/slstm")`.

A factory is registered with `@register_predictor(name)` and has the signature
`factory(arg: str | None) -> Predictor`, where `arg` is the PATH after '=' in the spec (None
when the spec is a bare name). Factories that need a path call `require_path`, those that take
none call `reject_arg`; both raise `PredictorSpecError`. The built-in modules are imported lazily
on first lookup so that importing the registry stays cheap and import cycles cannot form.

`make_predictors(specs)` builds several at once for a command: {label: predictor} with label =
`spec_label(spec)`; a label given twice is refused before anything is built, since tables, run
ids and recordings are keyed by it.

Labels: a spec's label is its NAME ("fmnet=runs/x" -> "fmnet"), or the LABEL of an optional
prefix "LABEL@SPEC" ("uni@fmnet=runs/a", "mtp3@fmnet=runs/b", "mine@my_preds:make=1"), so two
predictors of one factory can sit in one command. LABEL is letters, digits, '_' and '-' (it names
files: run ids, recordings); it may not be the name of another registered predictor ("ukf@cv"
would put cv's numbers in ukf's rows). The '@' counts as a prefix only before the first '=', so
a PATH / ARG may hold '@'.

The rate a predictor wants to be called at is its own `predict_hz` attribute; `predict_hz_of`
reads it, with DEFAULT_PREDICT_HZ (10 Hz: every 0.1 s tick) for a predictor that sets none.

External predictors: a spec "MODULE:FACTORY" or "MODULE:FACTORY=ARG" (the name holds a ':')
imports MODULE (it must be importable: installed, or on PYTHONPATH / the current directory) and
calls its FACTORY(ARG or None), which must return a `sim.types.Predictor`; ARG is passed as the
string it is (no path check). Its label is "MODULE:FACTORY". Nothing in the project changes; see
docs/predictors.md and examples/. A module that does not import, a missing or non-callable factory
and a factory that does not return a Predictor each raise a one-line PredictorSpecError.

The "oracle" factory returns an *unbound* `OraclePredictor`: the caller, which owns the ground
truth, binds it with `OraclePredictor.with_truth(source)` (see predictor.baselines.oracle)
before calling `predict`.
"""

from __future__ import annotations

import importlib
import re
from pathlib import Path
from typing import Callable

from sim.types import Predictor

__all__ = [
    "PredictorSpecError",
    "register_predictor",
    "make_predictor",
    "make_predictors",
    "spec_label",
    "predict_hz_of",
    "DEFAULT_PREDICT_HZ",
    "list_predictors",
    "parse_spec",
    "split_label",
    "require_path",
    "reject_arg",
]

Factory = Callable[[str | None], Predictor]

# Modules whose import registers the built-in predictors. Those in _OPTIONAL_MODULES may not
# exist yet (written by another part of the project); a missing one is skipped, nothing else is.
_BUILTIN_MODULES = ("predictor.baselines", "predictor.fmnet_predictor")
_OPTIONAL_MODULES = frozenset({"predictor.fmnet_predictor"})

DEFAULT_PREDICT_HZ = 10.0  # Hz; every tick of the 10 Hz simulation

_LABEL = re.compile(r"[A-Za-z0-9_-]+")
_FACTORIES: dict[str, Factory] = {}
_builtins_loaded = False


class PredictorSpecError(ValueError):
    """A predictor spec names an unknown predictor, lacks a required PATH or names a missing one."""


def register_predictor(name: str) -> Callable[[Factory], Factory]:
    """Decorator registering `factory(arg: str | None) -> Predictor` under `name`.

    Raises ValueError if `name` is empty, contains '=' or is already registered.
    """
    if not name or "=" in name:
        raise ValueError(f"invalid predictor name {name!r}")

    def decorate(factory: Factory) -> Factory:
        if name in _FACTORIES:
            raise ValueError(f"predictor {name!r} is already registered")
        _FACTORIES[name] = factory
        return factory

    return decorate


def _load_builtins() -> None:
    global _builtins_loaded
    if _builtins_loaded:
        return
    _builtins_loaded = True
    for module in _BUILTIN_MODULES:
        try:
            importlib.import_module(module)
        except ModuleNotFoundError as e:
            if not (module in _OPTIONAL_MODULES and e.name == module):
                raise


def list_predictors() -> list[str]:
    """Sorted names of all registered predictors (built-ins included)."""
    _load_builtins()
    return sorted(_FACTORIES)


def split_label(spec: str) -> tuple[str | None, str]:
    """Split an optional "LABEL@" prefix off a spec: ("uni@fmnet=runs/a") -> ("uni", "fmnet=runs/a"),
    ("cv") -> (None, "cv"). The '@' is a prefix only before the first '=' (a PATH may hold one).

    Raises PredictorSpecError (one line, naming the spec) for a LABEL that is empty or holds
    anything but letters, digits, '_' and '-', for nothing after the '@', and for a second
    LABEL@ prefix."""
    text = str(spec).strip()
    if "@" not in text.partition("=")[0]:
        return None, text
    label, _, rest = text.partition("@")
    label, rest = label.strip(), rest.strip()
    if not _LABEL.fullmatch(label):
        raise PredictorSpecError(f"predictor spec {spec!r}: label {label!r} must be letters, "
                                 f"digits, '_' and '-' only (LABEL@SPEC)")
    if not rest:
        raise PredictorSpecError(f"predictor spec {spec!r}: no predictor after '{label}@'")
    if "@" in rest.partition("=")[0]:
        raise PredictorSpecError(f"predictor spec {spec!r}: one LABEL@ prefix only")
    return label, rest


def parse_spec(spec: str) -> tuple[str, str | None]:
    """Split "name" or "name=PATH" (or "MODULE:FACTORY=ARG"), after an optional "LABEL@" prefix
    (`split_label`, dropped here), into (name, PATH / ARG or None). Raises PredictorSpecError if
    empty or for a bad label."""
    _, rest = split_label(spec)
    name, sep, arg = rest.partition("=")
    name = name.strip()
    if not name:
        raise PredictorSpecError(f"empty predictor spec {spec!r} (expected NAME or NAME=PATH)")
    if sep and not arg.strip():
        raise PredictorSpecError(f"predictor spec {spec!r}: empty PATH after '='")
    return name, (arg.strip() if sep else None)


def make_predictor(spec: str) -> Predictor:
    """Build a predictor from "name", "name=PATH", or an external "MODULE:FACTORY[=ARG]", each
    with an optional "LABEL@" prefix (ignored here: the label is the caller's key).

    Raises PredictorSpecError (one line) for an unknown name (listing the valid ones), a PATH that
    does not exist, a PATH missing / given where the predictor needs none / one, and for an
    external spec whose module does not import, whose factory is missing, or whose factory does
    not return a Predictor.
    """
    name, arg = parse_spec(spec)
    if ":" in name:
        return _make_external(name, arg)
    _load_builtins()
    if name not in _FACTORIES:
        valid = ", ".join(sorted(_FACTORIES))
        raise PredictorSpecError(f"unknown predictor {name!r} (valid: {valid})")
    if arg is not None and not Path(arg).exists():
        raise PredictorSpecError(f"predictor {name!r}: path {arg!r} does not exist")
    return _FACTORIES[name](arg)


def _make_external(name: str, arg: str | None) -> Predictor:
    """Import MODULE of "MODULE:FACTORY", call FACTORY(arg) and check it returned a Predictor."""
    module_name, _, factory_name = name.partition(":")
    if not module_name or not factory_name or ":" in factory_name:
        raise PredictorSpecError(f"predictor spec {name!r}: expected MODULE:FACTORY[=ARG]")
    try:
        module = importlib.import_module(module_name)
    except Exception as e:  # ImportError, SyntaxError, or whatever the module raises
        msg = " ".join(str(e).split())
        raise PredictorSpecError(f"predictor {name!r}: module {module_name!r} does not import "
                                 f"({type(e).__name__}: {msg})") from None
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


def spec_label(spec: str) -> str:
    """The label of a spec in tables, run ids and recordings: the LABEL of "LABEL@SPEC", else its
    NAME ("fmnet=runs/x" -> "fmnet", "uni@fmnet=runs/x" -> "uni").

    Raises PredictorSpecError for an empty spec, an empty PATH or a bad label (`split_label`).
    """
    name, _ = parse_spec(spec)  # the whole spec is checked, not only its label
    label, _ = split_label(spec)
    return label if label is not None else name


def make_predictors(specs) -> dict[str, Predictor]:
    """{label: predictor} for the specs, in their order; label = `spec_label(spec)`.

    Raises PredictorSpecError (one line) for a label given twice and for a LABEL@ that is the
    name of another registered predictor (both checked before anything is built), for what
    `make_predictor` rejects, and for a predictor that fails to load (e.g. a checkpoint of the
    wrong kind): then the message is "SPEC: ErrorType: message".
    """
    specs = [str(s) for s in specs]
    first: dict[str, str] = {}
    for spec in specs:
        label = spec_label(spec)
        if label in first:
            raise PredictorSpecError(
                f"predictor {label!r} given more than once ({first[label]!r}, {spec!r}): tables, "
                f"run ids and recordings are keyed by the label; give each its own as "
                f"LABEL@SPEC (e.g. a@{spec.strip()})")
        first[label] = spec
    for label, spec in first.items():
        name = parse_spec(spec)[0]
        if label != name and label in list_predictors():
            raise PredictorSpecError(
                f"predictor spec {spec!r}: label {label!r} is the name of another predictor; "
                f"choose another LABEL")
    return {label: _build(spec) for label, spec in first.items()}


def _build(spec: str) -> Predictor:
    try:
        return make_predictor(spec)
    except PredictorSpecError:
        raise
    except Exception as e:  # a checkpoint of the wrong kind, unreadable run.json, ...
        msg = " ".join(str(e).split())
        raise PredictorSpecError(f"{spec}: {type(e).__name__}: {msg}") from e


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
