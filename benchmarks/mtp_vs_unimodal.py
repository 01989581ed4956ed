"""Paired comparison of two `metrics.evaluate` outputs on the same samples, e.g. an MTP FMNet
against the unimodal FMNet of the same scale (evaluate keys tables by predictor name, so two
fmnet runs are evaluated separately, with the same data / split / stride / max-samples / seed,
which select the same samples).

    python benchmarks/mtp_vs_unimodal.py out/ev_uni out/ev_mtp3 --predictor fmnet

Per actor type: the mean of each metric (most-likely ADE, FDE, minADE_M, minFDE_M, miss rate at
2 m) in both runs over the samples both scored, and the paired difference B - A with a 95 %
interval resampling actors (`metrics.scoring.displacement.cluster_bootstrap_ci`); the verdict ("B lower",
"B higher", "no difference at 95 %") is read off that interval. Exit 2 with one line for a
missing folder, a predictor absent from one run, or runs with no sample in common.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

METRICS = (("ade", "ADE most likely"), ("fde_6s", "FDE most likely"), ("min_ade", "minADE_M"),
           ("min_fde", "minFDE_M"), ("miss", "miss rate @2 m"))


def _load(folder: Path, predictor: str) -> dict:
    import pyarrow.parquet as pq

    path = folder / "errors.parquet"
    if not path.is_file():
        raise SystemExit(f"mtp_vs_unimodal: {path} not found (a metrics.evaluate --out folder)")
    t = pq.read_table(path).to_pydict()
    keep = [i for i, p in enumerate(t["predictor"]) if p == predictor]
    if not keep:
        raise SystemExit(f"mtp_vs_unimodal: predictor {predictor!r} not in {path}")

    if "min_ade" not in t:  # a run with only unimodal predictors: M = 1
        t["min_ade"], t["min_fde"] = t["ade"], t["fde_6s"]
        t["miss"] = [None if f is None or f != f else float(f > 2.0) for f in t["fde_6s"]]
    rows = {}
    for i in keep:
        rows[(t["shard"][i], int(t["frame"][i]), t["actor_id"][i])] = {
            "actor_type": t["actor_type"][i], **{k: t[k][i] for k, _ in METRICS}}
    return rows


def compare(a: dict, b: dict, *, seed: int = 0) -> list[dict]:
    """Rows {actor_type, metric, n, a, b, diff, lo, hi, verdict} over the common samples."""
    from metrics.scoring.displacement import cluster_bootstrap_ci, interval_reading

    common = sorted(set(a) & set(b))
    if not common:
        raise SystemExit("mtp_vs_unimodal: the two runs share no sample (same data, split, "
                         "stride, max-samples and seed?)")
    out = []
    for typ in ("pedestrian", "bicycle"):
        keys = [k for k in common if a[k]["actor_type"] == typ]
        for m, label in METRICS:
            va = np.array([a[k][m] for k in keys], dtype=np.float64)
            vb = np.array([b[k][m] for k in keys], dtype=np.float64)
            ok = np.isfinite(va) & np.isfinite(vb)
            if not ok.any():
                continue
            d = vb[ok] - va[ok]
            lo, hi = cluster_bootstrap_ci(d, [f"{k[0]}/{k[2]}" for k, o in zip(keys, ok) if o],
                                          seed=seed)
            verdict = interval_reading(lo, hi, "B")
            out.append({"actor_type": typ, "metric": label, "n": int(ok.sum()),
                        "a": float(va[ok].mean()), "b": float(vb[ok].mean()),
                        "diff": float(d.mean()), "lo": lo, "hi": hi, "verdict": verdict})
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python benchmarks/mtp_vs_unimodal.py",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("run_a", type=Path, help="metrics.evaluate --out folder of A (reference)")
    p.add_argument("run_b", type=Path, help="metrics.evaluate --out folder of B")
    p.add_argument("--predictor", default="fmnet", help="predictor label in both runs")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    try:
        rows = compare(_load(args.run_a, args.predictor), _load(args.run_b, args.predictor),
                       seed=args.seed)
    except SystemExit as e:
        print(e, file=sys.stderr)
        return 2
    print(f"A = {args.run_a}, B = {args.run_b} (predictor {args.predictor}); paired over the "
          f"samples both scored, 95 % intervals resampling actors")
    print("| actor type | metric | n | A | B | B - A [95 %] | verdict |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['actor_type']} | {r['metric']} | {r['n']} | {r['a']:.3f} | {r['b']:.3f} | "
              f"{r['diff']:+.3f} [{r['lo']:+.3f}, {r['hi']:+.3f}] | {r['verdict']} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
