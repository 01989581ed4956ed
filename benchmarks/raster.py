"""Rasterizer speed: predictor.raster (PAPER preset) against a straightforward reference
renderer, on ONE core, for every VRU of one busy tick.

The reference draws, per sample, every polygon, lane segment, signal and box that touches the
sample's patch in world space (north up, one OpenCV call each, like the nuScenes devkit's map
rasterizer), then rotates the patch about the target with cv2.warpAffine and crops it.

    .venv/bin/python benchmarks/raster.py                 # synthetic busy city (said in output)
    .venv/bin/python benchmarks/raster.py --data DIR      # busiest tick of the first shard

Prints ms per raster for both, their ratio, and the fraction of pixels on which they agree.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import math  # noqa: E402
import pathlib  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))

from predictor import raster as R  # noqa: E402
from sim.hdmap import Centerlines, HDMap, PolygonLayer, StopLines  # noqa: E402
from sim.types import VRU_TYPES, ActorType, SignalStates, Tracks, wrap_angle  # noqa: E402

# ------------------------------------------------------------------------ reference -------


def reference_render(hdmap: HDMap, tracks: Tracks, signals: SignalStates, target_ids,
                     config: R.RasterConfig) -> np.ndarray:
    """(N, 3, n, n) uint8 rasters drawn the straightforward way (RGB presets only)."""
    if config.learned_colors:
        raise ValueError("reference_render: RGB presets only")
    cols = tracks.index_of(target_ids)
    out = np.zeros((len(cols), 3, config.size_px, config.size_px), np.uint8)
    for i, col in enumerate(cols):
        out[i] = _reference_one(hdmap, tracks, signals, int(col), config).transpose(2, 0, 1)
    return out


def _reference_one(hdmap, tracks, signals, col, cfg) -> np.ndarray:
    n, res = cfg.size_px, cfg.resolution_m
    heading = float(wrap_angle(tracks.heading_rad[-1, col]))
    ref = heading if cfg.rotate else math.pi / 2
    m = R.raster_from_world(tracks.xy_m[-1, col][None], np.array([heading]), cfg)[0]
    centre_m = R.world_to_raster(np.array([(n - 1) / 2, (n - 1) / 2]), np.linalg.inv(m))
    side = int(math.ceil(n * math.sqrt(2))) + 4
    half = (side - 1) / 2
    # patch: north up, centre_m at the patch centre
    patch_from_world = np.array([[1 / res, 0, half - centre_m[0] / res],
                                 [0, -1 / res, half + centre_m[1] / res], [0, 0, 1]])
    lo, hi = centre_m - half * res, centre_m + half * res
    img = np.zeros((side, side, 3), np.uint8)

    def px(pts):
        return np.rint(R.world_to_raster(np.asarray(pts), patch_from_world) * 16).astype(np.int32)

    def inside(pts):
        p = np.asarray(pts).reshape(-1, 2)
        return (p.max(0) >= lo).all() and (p.min(0) <= hi).all()

    _reference_map(img, hdmap, signals, cfg, ref, px, inside)
    _reference_actors(img, tracks, col, cfg, px, inside)
    rot = cv2.getRotationMatrix2D((half, half), 90.0 - math.degrees(ref), 1.0)
    rot[:, 2] -= half - (n - 1) / 2  # crop: patch centre -> raster centre
    return cv2.warpAffine(img, rot, (n, n), flags=cv2.INTER_NEAREST)


def _reference_map(img, hdmap, signals, cfg, ref, px, inside) -> None:
    """Every map element touching the patch, one OpenCV call each, in painting order."""
    for name, rgb in R.AREA_LAYERS:
        lay = hdmap.layer(name)
        for p in range(lay.num):
            if inside(lay.polygon(p)):
                cv2.fillPoly(img, [px(lay.polygon(p))], rgb, cv2.LINE_8, 4)
    state = signals.as_dict()
    cw = hdmap.layer("crosswalk")
    for p in range(cw.num):
        if inside(cw.polygon(p)):
            red = R.signal_class([state.get((cw.tls_id[p], int(cw.link_index[p])), "O")])[0] == 0
            rgb = R.CROSSWALK_INACTIVE_RGB if red and cfg.traffic_lights else R.CROSSWALK_RGB
            cv2.fillPoly(img, [px(cw.polygon(p))], rgb, cv2.LINE_8, 4)
    bike = hdmap.layer("bike_lane")
    for p in range(bike.num):
        if inside(bike.polygon(p)):
            cv2.fillPoly(img, [px(bike.polygon(p))], R.BIKE_LANE_RGB, cv2.LINE_8, 4)
    segs, head = hdmap.centerlines.segments()
    bins = cfg.lane_hue_bins
    for seg, h in zip(segs, head):
        if not inside(seg):
            continue
        if cfg.lane_heading:
            b = int(math.floor(((h - ref) % (2 * math.pi)) * bins / (2 * math.pi) + 0.5)) % bins
            rgb = tuple(int(v) for v in R.hue_rgb(b * 360.0 / bins))
        else:
            rgb = R.LANE_CONST_RGB
        a, c = px(seg)
        cv2.line(img, tuple(a), tuple(c), rgb, cfg.lane_thickness_px, cv2.LINE_8, 4)
    if cfg.traffic_lights:
        sl = hdmap.stop_lines
        for j in range(sl.num):
            cls = R.signal_class([state.get((sl.tls_id[j], int(sl.link_index[j])), "O")])[0]
            if sl.kind[j] == "lane" and cls >= 0 and inside(sl.center_m[j]):
                cen = tuple(px(sl.center_m[j]))
                cv2.circle(img, cen, int(round(cfg.tl_radius_m / cfg.resolution_m * 16)),
                           R.TL_RGB[R.TL_CLASSES[cls]], -1, cv2.LINE_8, 4)


def _reference_actors(img, tracks, col, cfg, px, inside) -> None:
    th = min(tracks.num_ticks, cfg.history_ticks + 1)
    order = [a for a in range(tracks.num_actors) if a != col] + [col]
    for who in (order[:-1], order[-1:]):
        for k in range(th):
            t = tracks.num_ticks - th + k
            b = cfg.history_min_brightness
            bright = b + (1 - b) * k / (th - 1) if th > 1 else 1.0
            for a in who:
                if not tracks.valid[t, a]:
                    continue
                h = tracks.heading_rad[t, a]
                fwd = np.array([math.cos(h), math.sin(h)]) * tracks.length_m[a] / 2
                left = np.array([-math.sin(h), math.cos(h)]) * tracks.width_m[a] / 2
                c = tracks.xy_m[t, a]
                box = np.array([c + fwd + left, c + fwd - left, c - fwd - left, c - fwd + left])
                if inside(box):
                    rgb = R.TARGET_RGB if a == col else R.OTHER_RGB
                    cv2.fillConvexPoly(img, px(box), tuple(int(round(v * bright)) for v in rgb),
                                       cv2.LINE_8, 4)


# ------------------------------------------------------------------- synthetic city -------


def _rect(x0, y0, x1, y1):
    return [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]


def synthetic_city(*, blocks: int = 4, block_m: float = 100.0) -> HDMap:
    """A blocks x blocks grid of signalised junctions: 2 lanes each way, sidewalks, corner
    walking areas, crosswalks on every arm, bike lanes, turning arcs in every junction."""
    road, junc, walk, side, cross, bike, lines = [], [], [], [], [], [], []
    stops, cw_tls, cw_link = [], [], []
    span = blocks * block_m
    for i in range(blocks + 1):
        c = i * block_m
        for horiz in (True, False):
            def P(u, v, horiz=horiz):  # along-axis u, across v
                return (u, c + v) if horiz else (c + v, u)
            road.append([P(*q) for q in ((0, -7), (span, -7), (span, 7), (0, 7))])
            for v0, v1 in ((-10, -7), (7, 10)):
                side.append([P(*q) for q in ((0, v0), (span, v0), (span, v1), (0, v1))])
            bike.append([P(*q) for q in ((0, -7), (span, -7), (span, -5.5), (0, -5.5))])
            for v in (-5.25, -1.75):
                lines.append([P(u, v) for u in np.linspace(0, span, 2 * blocks + 1)])
            for v in (1.75, 5.25):
                lines.append([P(u, v) for u in np.linspace(span, 0, 2 * blocks + 1)])
    for i in range(blocks + 1):
        for j in range(blocks + 1):
            x, y, tls = i * block_m, j * block_m, f"J{i}_{j}"
            junc.append(_rect(x - 10, y - 10, x + 10, y + 10))
            walk += [_rect(x + sx * 7, y + sy * 7, x + sx * 10, y + sy * 10)
                     for sx in (-1, 1) for sy in (-1, 1)]
            for k, (dx, dy) in enumerate(((-1, 0), (1, 0), (0, -1), (0, 1))):
                cx, cy = x + dx * 12, y + dy * 12
                cross.append(_rect(cx - 1.5, cy - 7, cx + 1.5, cy + 7) if dx else
                             _rect(cx - 7, cy - 1.5, cx + 7, cy + 1.5))
                cw_tls.append(tls)
                cw_link.append(8 + k)
                ux, uy = -dx, -dy  # travel direction of the incoming lanes on this arm
                for li, off in enumerate((1.75, 5.25)):
                    px_, py_ = x + dx * 10 + uy * off, y + dy * 10 - ux * off
                    stops.append(([(px_ - uy * 1.75, py_ + ux * 1.75),
                                   (px_ + uy * 1.75, py_ - ux * 1.75)], tls, 2 * k + li))
            for q in range(4):  # right-turn arcs
                a0 = q * math.pi / 2
                arc = [(x + 10 * math.cos(a0 + t) * 1.0, y + 10 * math.sin(a0 + t))
                       for t in np.linspace(0, math.pi / 2, 9)]
                lines.append(arc)
    polygons = {
        "road": PolygonLayer.from_list(range(len(road)), road),
        "junction": PolygonLayer.from_list(range(len(junc)), junc),
        "walkingarea": PolygonLayer.from_list(range(len(walk)), walk),
        "sidewalk": PolygonLayer.from_list(range(len(side)), side),
        "crosswalk": PolygonLayer.from_list(range(len(cross)), cross, cw_tls, cw_link),
        "bike_lane": PolygonLayer.from_list(range(len(bike)), bike),
    }
    sl = StopLines.from_list([s[0] for s in stops], [s[1] for s in stops],
                             [s[2] for s in stops], ["lane"] * len(stops),
                             [f"l{k}" for k in range(len(stops))])
    return HDMap(polygons, Centerlines.from_list(range(len(lines)), lines), sl, name="city")


def synthetic_tick(hdmap: HDMap, *, seed: int, peds: int = 150, bikes: int = 40,
                   cars: int = 80, blocks: int = 4, block_m: float = 100.0):
    """Tracks (11 ticks) of actors scattered on the city's sidewalks and roads + signals."""
    rng = np.random.default_rng(seed)
    kinds = [ActorType.PEDESTRIAN] * peds + [ActorType.BICYCLE] * bikes + [ActorType.VEHICLE] * cars
    sizes = {ActorType.PEDESTRIAN: (0.5, 0.5), ActorType.BICYCLE: (1.8, 0.6),
             ActorType.VEHICLE: (4.5, 1.8)}
    offset = {ActorType.PEDESTRIAN: 8.5, ActorType.BICYCLE: 6.25, ActorType.VEHICLE: 1.75}
    speed = {ActorType.PEDESTRIAN: 1.3, ActorType.BICYCLE: 4.0, ActorType.VEHICLE: 9.0}
    n, t = len(kinds), np.arange(11) * 0.1
    xy, head = np.zeros((11, n, 2)), np.zeros((11, n))
    for a, k in enumerate(kinds):
        c = rng.integers(0, blocks + 1) * block_m
        u = rng.uniform(15, blocks * block_m - 15)
        sgn = rng.choice([-1.0, 1.0])
        horiz = rng.random() < 0.5
        p = np.array([u, c - sgn * offset[k]]) if horiz else np.array([c + sgn * offset[k], u])
        h = (0.0 if sgn > 0 else math.pi) if horiz else (math.pi / 2 if sgn > 0 else -math.pi / 2)
        h += rng.normal(0, 0.05)
        d = np.array([math.cos(h), math.sin(h)]) * speed[k]
        xy[:, a] = p + (t - t[-1])[:, None] * d
        head[:, a] = h
    size = np.array([sizes[k] for k in kinds])
    vel = np.gradient(xy, 0.1, axis=0)
    tracks = Tracks(np.array([f"a{a}" for a in range(n)], dtype=object),
                    np.array(kinds, np.int8), size[:, 0], size[:, 1], t,
                    np.ones((11, n), bool), xy, vel, np.zeros_like(vel), head, np.zeros_like(head))
    tls = [f"J{i}_{j}" for i in range(blocks + 1) for j in range(blocks + 1)]
    state = [rng.choice(list("GGrry")) for _ in tls for _ in range(12)]
    sig = SignalStates(np.array([s for s in tls for _ in range(12)], dtype=object),
                       np.tile(np.arange(12, dtype=np.int32), len(tls)),
                       np.array(state, dtype="<U1"))
    return tracks, sig


# --------------------------------------------------------------------------- driver -------


def _from_shard(data_dir: str):
    from sim.dataset import Shard, list_shards  # lazy: the dataset module is optional here

    shards = list_shards(data_dir)
    if not shards:
        raise SystemExit(f"error: no shards under {data_dir}")
    shard = Shard.open(shards[0])
    samples = shard.samples(actor_types=VRU_TYPES)
    if not len(samples):
        raise SystemExit(f"error: shard {shards[0]} has no VRU samples")
    frames, counts = np.unique(samples["frame"], return_counts=True)
    frame = int(frames[np.argmax(counts)])
    ctx = shard.context(frame)
    vru = ctx.tracks.is_vru & ctx.tracks.valid[-1]
    label = f"shard {shards[0].name} ({shard.meta.get('scenario')}), frame {frame}"
    return ctx.hdmap, ctx.tracks, ctx.signals, list(ctx.tracks.actor_ids[vru]), label


def _time(fn, repeats: int) -> tuple[float, float]:
    """Best (thread CPU time, wall time) of fn() over repeats after one warm-up call, seconds.
    CPU time leaves out waiting for a core on a shared machine; both are single-threaded."""
    fn()
    cpu = wall = math.inf
    for _ in range(repeats):
        c0, w0 = time.thread_time(), time.perf_counter()
        fn()
        cpu = min(cpu, time.thread_time() - c0)
        wall = min(wall, time.perf_counter() - w0)
    return cpu, wall


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", help="dataset dir with shards (default: synthetic busy city)")
    ap.add_argument("--repeats", type=int, default=5, help="timed repeats (best is reported)")
    ap.add_argument("--ref-samples", type=int, default=40,
                    help="targets the slow reference renders (default 40)")
    args = ap.parse_args(argv)
    cv2.setNumThreads(1)
    if args.data:
        hdmap, tracks, signals, ids, label = _from_shard(args.data)
    else:
        hdmap = synthetic_city()
        tracks, signals = synthetic_tick(hdmap, seed=0)
        vru = tracks.is_vru
        ids, label = list(tracks.actor_ids[vru]), "synthetic busy city (no shard given)"
    t0 = time.perf_counter()
    rz = R.Rasterizer(hdmap, R.PAPER)
    prep = time.perf_counter() - t0
    fast = np.array(_time(lambda: rz.render(tracks, signals, ids), args.repeats)) / len(ids)
    ref_ids = ids[:args.ref_samples]
    ref = np.array(_time(lambda: reference_render(hdmap, tracks, signals, ref_ids, R.PAPER),
                         max(1, args.repeats // 3))) / len(ref_ids)
    a = rz.render(tracks, signals, ref_ids).images
    b = reference_render(hdmap, tracks, signals, ref_ids, R.PAPER)
    agree = float((a == b).all(axis=1).mean())
    print(f"scene: {label}; {len(ids)} VRU targets, {tracks.num_actors} actors, one core "
          f"(load average {os.getloadavg()[0]:.1f})")
    print(f"map preparation (once per map): {prep * 1e3:.1f} ms")
    print(f"fast      (PAPER 300x300): {fast[0] * 1e3:.3f} ms CPU per raster "
          f"({fast[1] * 1e3:.3f} ms wall)")
    print(f"reference (PAPER 300x300): {ref[0] * 1e3:.3f} ms CPU per raster "
          f"({ref[1] * 1e3:.3f} ms wall; {len(ref_ids)} targets)")
    print(f"speed-up: {ref[0] / fast[0]:.1f}x CPU ({ref[1] / fast[1]:.1f}x wall); "
          f"pixels identical to the reference: {agree:.1%}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
