"""`python -m predictor.raster`: write rasters of a dataset shard as PNG, like the paper's
Figure 1 (ground-truth future green, a predictor's prediction blue), or a contact sheet of a
few samples under every raster preset (Figures 4 / 5 style).

    python -m predictor.raster --data DIR --shard NAME --frame F [--actor ID] --config PAPER \\
        --png out.png [--predictor SPEC]
    python -m predictor.raster --data DIR --sheet --png sheet.png [--samples 4] [--seed 0]

Bad input (missing folder / shard / frame / actor, unknown preset or predictor) prints one
`error:` line and exits with status 2.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from predictor import raster as R
from sim.types import VRU_TYPES

__all__ = ["CliError", "build_parser", "draw_path", "render_frame", "tile", "contact_sheet", "run",
           "main", "GT_RGB", "PRED_RGB"]

GT_RGB = (0, 255, 0)
PRED_RGB = (40, 120, 255)


class CliError(Exception):
    """A one-line user-facing error."""


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="python -m predictor.raster", description=__doc__.split("\n\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="presets: " + ", ".join(R.RASTER_PRESETS))
    ap.add_argument("--data", required=True, help="dataset folder holding shard folders")
    ap.add_argument("--shard", help="shard folder name (default: the first shard)")
    ap.add_argument("--frame", type=int, help="frame number (required without --sheet)")
    ap.add_argument("--actor", help="one target actor id (default: every VRU of the frame)")
    ap.add_argument("--config", default="PAPER", help="raster preset name (default PAPER)")
    ap.add_argument("--size", type=int, help="scale the preset to SIZE px keeping its 60 m view")
    ap.add_argument("--predictor", help="predictor spec (name or name=PATH) drawn in blue")
    ap.add_argument("--png", required=True, help="output PNG path")
    ap.add_argument("--sheet", action="store_true",
                    help="contact sheet: --samples VRU samples (rows) under every preset")
    ap.add_argument("--samples", type=int, default=4, help="samples on the sheet (default 4)")
    ap.add_argument("--seed", type=int, default=0, help="sample choice for --sheet (default 0)")
    return ap


def _open_shard(data: str, name: str | None):
    from sim.dataset import open_shard  # lazy: keeps `--help` cheap

    try:
        return open_shard(data, name)
    except Exception as e:  # noqa: BLE001 - one line for any unreadable folder or shard
        raise CliError(str(e)) from None


def _config(name: str, size: int | None) -> R.RasterConfig:
    try:
        cfg = R.get_preset(name)
    except KeyError as e:
        raise CliError(f"--config: {e.args[0]}") from None
    if size is not None:
        if size < 8:
            raise CliError(f"--size: {size} < 8")
        cfg = R.scaled(cfg, size)
    return cfg


def draw_path(rgb: np.ndarray, xy_m: np.ndarray, valid: np.ndarray, mat: np.ndarray,
              colour) -> None:
    """Draw a world trajectory (H, 2) with validity (H,) into rgb (n, n, 3) in place."""
    px = R.world_to_raster(xy_m[valid], mat)
    if len(px) >= 2:
        pts = np.rint(px * 16).astype(np.int32).reshape(-1, 1, 2)
        cv2.polylines(rgb, [pts], False, colour, 2, cv2.LINE_AA, 4)
    for col, row in px[9::10]:  # a dot every second
        cv2.circle(rgb, (int(round(col)), int(round(row))), 1, colour, -1)


def _prediction(spec: str | None, shard, frame: int, ctx, ids) -> np.ndarray | None:
    if spec is None:
        return None
    try:
        from predictor.predictors import make_predictor  # lazy: torch-heavy, optional here

        from predictor.baselines.oracle import ShardFuture, bind_truth

        # the oracle answers from the shard's ground truth
        pred = bind_truth({"p": make_predictor(spec)}, ShardFuture(shard, frame))["p"]
        return np.asarray(pred.predict(ctx, list(ids)))
    except (ImportError, ValueError, KeyError, OSError) as e:
        raise CliError(f"--predictor {spec!r}: {e}") from None


def render_frame(shard, frame: int, actor: str | None, cfg: R.RasterConfig,
                 spec: str | None = None, rasterizer: R.Rasterizer | None = None
                 ) -> list[tuple[str, np.ndarray]]:
    """[(label, (n, n, 3) RGB)] for the actor or every VRU tracked at `frame`; pass a
    `rasterizer` built on shard.hdmap with `cfg` to reuse its map preparation."""
    if frame not in set(shard.frames.tolist()):
        raise CliError(f"--frame {frame}: not in shard {shard.name} "
                       f"({shard.frames.min()}..{shard.frames.max()})")
    ctx = shard.context(frame)
    tracks = ctx.tracks
    if actor is not None:
        if actor not in set(tracks.actor_ids.tolist()):
            raise CliError(f"--actor {actor!r}: not tracked at frame {frame}")
        ids = [actor]
    else:
        vru = tracks.is_vru & tracks.valid[-1]
        ids = list(tracks.actor_ids[vru])
        if not ids:
            raise CliError(f"--frame {frame}: no VRU tracked in shard {shard.name}")
    rasterizer = rasterizer or R.Rasterizer(shard.hdmap, cfg)
    batch = rasterizer.render(tracks, ctx.signals, ids)
    rgb = R.colorize(batch.images, cfg)
    fut_xy, fut_ok = shard.future(frame, ids)
    pred = _prediction(spec, shard, frame, ctx, ids)
    for k in range(len(ids)):
        draw_path(rgb[k], fut_xy[k], fut_ok[k], batch.raster_from_world[k], GT_RGB)
        if pred is not None:
            draw_path(rgb[k], pred[k], np.ones(len(pred[k]), bool),
                      batch.raster_from_world[k], PRED_RGB)
    return [(str(a), rgb[k]) for k, a in enumerate(ids)]


def _label(img: np.ndarray, text: str) -> np.ndarray:
    img = np.ascontiguousarray(img)
    cv2.putText(img, text, (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1,
                cv2.LINE_AA)
    return img


def tile(images: list[np.ndarray], cols: int) -> np.ndarray:
    """Grid of equally sized (n, n, 3) images, `cols` per row, black padding."""
    n = images[0].shape[0]
    rows = math.ceil(len(images) / cols)
    out = np.zeros((rows * n, cols * n, 3), np.uint8)
    for k, img in enumerate(images):
        r, c = divmod(k, cols)
        out[r * n:(r + 1) * n, c * n:(c + 1) * n] = img
    return out


def contact_sheet(shard, samples: int, *, seed: int) -> np.ndarray:
    """One row per sample, one column per preset (all at 300 px), ground truth in green."""
    index = shard.samples(actor_types=VRU_TYPES)
    if not len(index):
        raise CliError(f"shard {shard.name}: no VRU samples")
    rng = np.random.default_rng(seed)
    pick = np.sort(rng.choice(len(index), size=min(samples, len(index)), replace=False))
    cells = []
    rasterizers = {name: R.Rasterizer(shard.hdmap, cfg) for name, cfg in R.RASTER_PRESETS.items()}
    for s in tqdm(pick, desc="sheet", unit="sample", disable=not sys.stderr.isatty()):
        frame, actor = int(index["frame"][s]), str(index["actor_id"][s])
        for name, cfg in R.RASTER_PRESETS.items():
            (label, img), = render_frame(shard, frame, actor, cfg, rasterizer=rasterizers[name])
            cells.append(_label(img, f"{name} {label}@{frame}"))
    return tile(cells, len(R.RASTER_PRESETS))


def _write_png(path: str, rgb: np.ndarray) -> None:
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(path, cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)):
        raise CliError(f"--png {path}: could not write")


def run(args: argparse.Namespace) -> str:
    """Execute parsed arguments; returns a one-line summary. Raises CliError."""
    if not Path(args.data).is_dir():
        raise CliError(f"--data {args.data}: folder not found")
    if args.samples < 1:
        raise CliError(f"--samples: {args.samples} < 1")
    cfg = _config(args.config, args.size)
    if not args.sheet and args.frame is None:
        raise CliError("--frame is required without --sheet")
    shard = _open_shard(args.data, args.shard)
    if args.sheet:
        sheet = contact_sheet(shard, args.samples, seed=args.seed)
        _write_png(args.png, sheet)
        return f"wrote {args.png}: {args.samples} samples x {len(R.RASTER_PRESETS)} presets"
    cells = [_label(img, label) for label, img in
             render_frame(shard, args.frame, args.actor, cfg, args.predictor)]
    _write_png(args.png, tile(cells, math.ceil(math.sqrt(len(cells)))))
    return f"wrote {args.png}: {len(cells)} raster(s) of frame {args.frame}"


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        print(run(args))
    except CliError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
