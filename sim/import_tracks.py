"""`python -m sim.import_tracks`: recorded trajectories in, as ordinary shards.

Reads ETH/UCY text files (`frame agent x y`, metres, 2.5 Hz) or Stanford Drone annotation files
(`track xmin ymin xmax ymax frame lost occluded generated "label"`, pixels, 30 fps, with
--metres-per-pixel), resamples them to 10 Hz, runs the synthetic perception + UKF tracker and
writes one shard per file (empty map, no signals) that `metrics.evaluate`, `metrics.realism` and
`metrics.replay` read like a simulated one. The work is in `sim.dataset.recorded`; docs/recorded.md
describes the formats and the usual terms of their licences. Exit 2 with one line on bad input.
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

from sim.common.errors import one_line
from sim.dataset.recorded import (FORMATS, RecordError, read_eth_ucy, read_stanford_drone,
                                  resample, source_info, write_recorded_shard)

__all__ = ["main", "scenario_names"]


def scenario_names(files: list[Path], name: str | None) -> list[str]:
    """One scenario name per file (its shard is `<name>_s<seed:03d>`): `--name` (one file only)
    or the file's stem (for a Stanford Drone `annotations.txt`, `<scene>_<video>` from its
    folders). Raises RecordError when two files would give one name."""
    if name is not None and len(files) > 1:
        raise RecordError("--name needs exactly one input file")
    stems = []
    for f in files:
        stem = name or (f"{f.parent.parent.name}_{f.parent.name}" if f.stem == "annotations"
                        else f.stem)
        stems.append(re.sub(r"[^A-Za-z0-9_.-]+", "_", stem).strip("._") or "recorded")
    dup = sorted({n for n in stems if stems.count(n) > 1})
    if dup:
        raise RecordError(f"two input files give the name {dup[0]} (use one --name per run)")
    return stems


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m sim.import_tracks", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("files", nargs="+", type=Path, help="recorded trajectory files")
    p.add_argument("--format", choices=FORMATS, required=True)
    p.add_argument("--out", type=Path, required=True, help="dataset folder (created)")
    p.add_argument("--metres-per-pixel", type=float, default=None,
                   help="Stanford Drone scale (m per pixel of the video; required there)")
    p.add_argument("--name", default=None,
                   help="scenario name of the shard (one file only; default: the file's stem)")
    p.add_argument("--seed", type=int, default=0, help="perception noise seed (default 0)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace shards made from other input or settings")
    return p


def main(argv=None) -> int:
    from sim.common.outputs import OutputError, check_out_dir

    args = _parser().parse_args(argv)
    try:
        if args.format == "stanford_drone" and args.metres_per_pixel is None:
            raise RecordError("--metres-per-pixel is required with --format stanford_drone")
        if not 0 <= args.seed < 2**31:
            raise RecordError(f"--seed must be in 0..{2**31 - 1}, got {args.seed}")
        for f in args.files:
            if not f.is_file():
                raise RecordError(f"{f}: file not found")
        names = scenario_names(args.files, args.name)
        check_out_dir(args.out)
        for path, name in zip(args.files, names):
            rec = (read_eth_ucy(path) if args.format == "eth_ucy"
                   else read_stanford_drone(path, args.metres_per_pixel))
            try:
                data = resample(rec)
            except RecordError as e:
                raise RecordError(f"{path}: {e}") from None
            scale = args.metres_per_pixel if args.format == "stanford_drone" else None
            shard, kept = write_recorded_shard(data, args.out, name, seed=args.seed,
                                               source=source_info(path, args.format, rec, scale),
                                               overwrite=args.overwrite)
            actors = len(set(data.actor_ids.tolist()))
            print(f"{shard}: {'already present' if kept else 'written'}; {actors} actors, "
                  f"{len(rec.t_s)} rows read, {int(data.frame[-1]) + 1} ticks"
                  + (f", dropped {rec.dropped}" if any(rec.dropped.values()) else ""))
    except (RecordError, OutputError, OSError) as e:
        print(f"sim.import_tracks: {one_line(e)}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
