"""`python -m metrics.compare_offline`: is one predictor better than others on the same samples?

Reads the `errors.parquet` of one or more `metrics.evaluate` runs (one row per scored sample and
predictor) and pairs the SUBJECT's rows with each reference predictor's rows by sample
("SHARD/FRAME/ACTOR": every predictor of one evaluation scores the same samples). Per actor type,
reference and metric (ADE over 6 s, DE@1s, DE@5s, FDE@6s) it reports the mean of the paired
difference SUBJECT - reference (metres; negative: the subject is better) with a 95 % percentile
bootstrap interval that resamples whole actors ("SHARD/ACTOR": one actor is scored at many
frames; `metrics.scoring.bootstrap`), and the reading of that interval ("fmnet lower", "fmnet
higher", "no difference at 95 %"). The verdict per actor type and reference is computed from the
readings: "better at every metric" only where every interval lies below 0.

Several --errors files are concatenated (e.g. a fresh-seed evaluation and a held-out scenario);
their shards must not overlap. The output (--out, markdown; --json for the numbers) names the
files, the samples, actors and shards behind every row, and the bootstrap seed.

Bad input (a missing or unreadable file, a file without the columns, an unknown predictor, an
unwritable --out) is one line on stderr with exit status 2, before anything is written.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shlex
import sys
from pathlib import Path

import numpy as np

from metrics.scoring.bootstrap import actor_keys, cluster_bootstrap_ci, interval_reading, interval_side
from sim.common.errors import describe, one_line
from sim.common.outputs import OutputError, check_out_file, write_text_atomic

__all__ = ["METRICS", "CompareError", "PairedRow", "load_errors", "paired_rows", "verdicts",
           "markdown", "build_parser", "main"]

# errors.parquet column -> table label (the paper's columns and the FDE)
METRICS = {"ade": "ADE 6 s", "de_1s": "DE@1s", "de_5s": "DE@5s", "fde_6s": "FDE@6s"}
_KEYS = ("shard", "frame", "actor_id", "actor_type", "predictor")
_TYPES = ("pedestrian", "bicycle", "vehicle")  # table order (ActorType order)


class CompareError(ValueError):
    """Bad input of the comparison; printed as one line by the CLI."""


@dataclasses.dataclass(frozen=True)
class PairedRow:
    """One paired difference: subject - reference in metres over n samples of `actors` actors;
    lo, hi its 95 % interval; reading its sign at 95 %."""

    actor_type: str
    reference: str
    metric: str
    n: int
    actors: int
    subject_mean: float
    reference_mean: float
    diff: float
    lo: float
    hi: float
    reading: str


def load_errors(paths) -> "pandas.DataFrame":  # noqa: F821 (pandas is imported lazily)
    """The rows of every errors.parquet in `paths`, concatenated. Raises CompareError naming the
    file for a missing file, a file pandas cannot read, missing columns, or shards that two files
    share (the same sample scored twice)."""
    import pandas as pd

    frames, seen = [], {}
    for path in map(Path, paths):
        if not path.is_file():
            raise CompareError(f"--errors {path}: no such file")
        try:
            df = pd.read_parquet(path)
        except Exception as e:  # pyarrow raises several types for a file that is not parquet
            raise CompareError(f"--errors {path}: not a readable parquet file ({describe(e)})") from None
        missing = [c for c in (*_KEYS, *METRICS) if c not in df.columns]
        if missing:
            raise CompareError(f"--errors {path}: missing column(s) {', '.join(missing)} "
                               "(expected the errors.parquet of metrics.evaluate)")
        for shard in sorted(set(df["shard"])):
            if shard in seen:
                raise CompareError(f"--errors {path}: shard {shard!r} is also in {seen[shard]}")
            seen[shard] = path
        frames.append(df[[*_KEYS, *METRICS]])
    if not frames:
        raise CompareError("--errors: give at least one errors.parquet")
    return pd.concat(frames, ignore_index=True)


def paired_rows(df, subject: str, references, *, seed: int = 0, n_boot: int = 1000) -> list[PairedRow]:
    """PairedRow per actor type (table order), reference (given order) and metric (METRICS order)
    of the rows of `df` (load_errors' columns). A sample counts for a metric where both
    predictors have it (NaN where the metric's mask does not count it). Raises CompareError for
    a predictor that is not in `df`."""
    names = set(df["predictor"])
    for name in (subject, *references):
        if name not in names:
            raise CompareError(f"predictor {name!r} is not in the errors (they have: "
                               f"{', '.join(sorted(names))})")
    if subject in references:
        raise CompareError(f"--against {subject}: the subject cannot be its own reference")
    rows = []
    types = [t for t in _TYPES if t in set(df["actor_type"])]
    for actor_type in types:
        part = df[df["actor_type"] == actor_type]
        key = ["shard", "frame", "actor_id"]
        mine = part.loc[part["predictor"] == subject, [*key, *METRICS]]
        for ref in references:
            theirs = part.loc[part["predictor"] == ref, [*key, *METRICS]]
            both = mine.merge(theirs, on=key, how="inner", suffixes=("_s", "_r")).set_index(key)
            for metric in METRICS:
                s = both[f"{metric}_s"].to_numpy(np.float64)
                r = both[f"{metric}_r"].to_numpy(np.float64)
                ok = np.isfinite(s) & np.isfinite(r)
                idx = both.index[ok]
                clusters = actor_keys(idx.get_level_values("shard"), idx.get_level_values("actor_id"))
                d = s[ok] - r[ok]
                lo, hi = cluster_bootstrap_ci(d, clusters, seed=seed, n=n_boot)
                nan = float("nan")
                rows.append(PairedRow(actor_type, ref, metric, int(ok.sum()), len(set(clusters)),
                                      float(s[ok].mean()) if ok.any() else nan,
                                      float(r[ok].mean()) if ok.any() else nan,
                                      float(d.mean()) if ok.any() else nan, lo, hi,
                                      interval_reading(lo, hi, subject)))
    return rows


def verdicts(rows: list[PairedRow], subject: str) -> list[str]:
    """One sentence per (actor type, reference), computed from the rows' intervals: better at
    every metric / worse at some / not resolved at some."""
    out = []
    for key in dict.fromkeys((r.actor_type, r.reference) for r in rows):
        group = [r for r in rows if (r.actor_type, r.reference) == key]
        sides = {r.metric: interval_side(r.lo, r.hi) for r in group}
        better = [METRICS[m] for m, s in sides.items() if s == -1]
        worse = [METRICS[m] for m, s in sides.items() if s == 1]
        open_ = [METRICS[m] for m, s in sides.items() if s in (0, None)]
        if len(better) == len(sides):
            text = f"better at every metric ({', '.join(better)})"
        else:
            parts = []
            if better:
                parts.append(f"better at {', '.join(better)}")
            if worse:
                parts.append(f"worse at {', '.join(worse)}")
            if open_:
                parts.append(f"not resolved at {', '.join(open_)}")
            text = "; ".join(parts)
        out.append(f"{key[0]}: {subject} vs {key[1]}: {text} (95 % intervals over "
                   f"{group[0].n} paired samples of {group[0].actors} actors).")
    return out


def markdown(rows: list[PairedRow], subject: str, *, files, df, seed: int, argv) -> str:
    """The page: command, scale, one table of paired differences, the computed verdicts."""
    shards = sorted(set(df["shard"]))
    lines = [f"# {subject} against the other predictors, paired by sample", "",
             "Command: `python -m metrics.compare_offline " + " ".join(map(shlex.quote, argv)) + "`",
             "",
             f"Errors: {', '.join(f'`{f}`' for f in files)}; {len(shards)} shard(s): "
             f"{', '.join(shards)}. Difference = {subject} - reference (m; negative: {subject} "
             f"better), mean over the samples both predictors score, 95 % percentile bootstrap "
             f"resampling actors (seed {seed}).", "",
             f"| actor type | reference | metric | n | actors | {subject} (m) | reference (m) | "
             "difference (m) | reading |", "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r.actor_type} | {r.reference} | {METRICS[r.metric]} | {r.n} | "
                     f"{r.actors} | {r.subject_mean:.3f} | {r.reference_mean:.3f} | "
                     f"{r.diff:+.3f} [{r.lo:+.3f}, {r.hi:+.3f}] | {r.reading} |")
    lines += ["", "## Verdicts", ""] + [f"- {v}" for v in verdicts(rows, subject)] + [""]
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m metrics.compare_offline",
        description="Paired differences (subject - reference) of ADE, DE@1s, DE@5s and FDE@6s "
                    "per actor type, from metrics.evaluate's errors.parquet, with 95 % "
                    "actor-clustered bootstrap intervals and computed verdicts.")
    p.add_argument("--errors", type=Path, nargs="+", required=True,
                   help="errors.parquet of metrics.evaluate runs (shards must not overlap)")
    p.add_argument("--subject", default="fmnet", help="the predictor compared (default fmnet)")
    p.add_argument("--against", nargs="+", default=["cv", "ukf", "social_lstm"],
                   help="reference predictors (default: cv ukf social_lstm)")
    p.add_argument("--seed", type=int, default=0, help="bootstrap seed (default 0)")
    p.add_argument("--out", type=Path, required=True, help="markdown page to write")
    p.add_argument("--json", type=Path, default=None, help="also write the rows as JSON here")
    return p


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    try:
        check_out_file(args.out, "--out")
        if args.json is not None:
            check_out_file(args.json, "--json")
        df = load_errors(args.errors)
        rows = paired_rows(df, args.subject, list(dict.fromkeys(args.against)), seed=args.seed)
    except (CompareError, OutputError) as e:
        print(f"metrics.compare_offline: {one_line(e)}", file=sys.stderr)
        return 2
    page = markdown(rows, args.subject, files=[str(f) for f in args.errors], df=df,
                    seed=args.seed, argv=argv)
    write_text_atomic(args.out, page)
    if args.json is not None:
        write_text_atomic(args.json, json.dumps({"argv": argv, "subject": args.subject,
                                                 "rows": [dataclasses.asdict(r) for r in rows]},
                                                indent=2) + "\n")
    for v in verdicts(rows, args.subject):
        print(v)
    print(f"wrote {args.out}" + (f" and {args.json}" if args.json else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
