"""Preparation speed against the I/O floor, in one run.

    python -m cdr.bench.prepare [--frames 500] [--workers 2] [--source ../shared/data/kitti/object]

Builds an object root of `--frames` frames (symlinks to the shared KITTI frames, repeated),
then times (a) `prepare` (LIDAR ground truth, table and crop cache) and (b) the I/O floor:
decode every image and read every `.bin`, with the same number of worker processes. The
ratio prepare / floor (frames/s) is the figure of merit; the target is >= 0.7."""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

from cdr.data.crops import CropSpec
from cdr.data.prepare import DataSpec, _Call, _map_frames, prepare
from cdr.data.readers import read_image_rgb, read_velodyne

DEFAULT_SOURCE = Path(__file__).resolve().parents[3] / "shared" / "data" / "kitti" / "object"
PARTS = {"image_2": ".png", "velodyne": ".bin", "calib": ".txt", "label_2": ".txt"}


def repeated_root(source: Path, dest: Path, frames: int) -> Path:
    ids = sorted(p.stem for p in (source / "training" / "image_2").iterdir())
    for part, suffix in PARTS.items():
        (dest / "training" / part).mkdir(parents=True)
        for i in range(frames):
            src = source / "training" / part / f"{ids[i % len(ids)]}{suffix}"
            (dest / "training" / part / f"{i:06d}{suffix}").symlink_to(src)
    return dest


def _read_frame(root: str, frame_id: str) -> int:
    base = Path(root) / "training"
    image = read_image_rgb(base / "image_2" / f"{frame_id}.png")
    points = read_velodyne(base / "velodyne" / f"{frame_id}.bin")
    return image.size + len(points)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=500)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--source", type=Path, default=DEFAULT_SOURCE)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        root = repeated_root(args.source, Path(tmp) / "kitti", args.frames)
        ids = [f"{i:06d}" for i in range(args.frames)]
        # alternate floor / prepare / floor and keep the better floor, so the ratio is not
        # flattered by a cold page cache on the first pass
        floors = []
        t0 = time.perf_counter()
        list(_map_frames(_Call(_read_frame, str(root)), ids, args.workers, "io floor"))
        floors.append(time.perf_counter() - t0)
        spec = DataSpec(name="bench", root=str(root), cache_dir=str(Path(tmp) / "cache"),
                        num_workers=args.workers)
        t0 = time.perf_counter()
        prepared = prepare(spec, CropSpec())
        t_prepare = time.perf_counter() - t0
        t0 = time.perf_counter()
        list(_map_frames(_Call(_read_frame, str(root)), ids, args.workers, "io floor"))
        floors.append(time.perf_counter() - t0)
        n_objects = prepared.summary["objects"]["total"]
    floor = min(floors)
    result = {"frames": args.frames, "workers": args.workers, "objects": n_objects,
              "prepare_frames_per_s": args.frames / t_prepare,
              "io_floor_frames_per_s": args.frames / floor,
              "ratio": floor / t_prepare}
    print(f"frames {args.frames}, workers {args.workers}, objects {n_objects}\n"
          f"prepare   {result['prepare_frames_per_s']:7.1f} frames/s\n"
          f"I/O floor {result['io_floor_frames_per_s']:7.1f} frames/s\n"
          f"ratio     {result['ratio']:7.2f} (target >= 0.7)")
    if args.json:
        args.json.write_text(json.dumps(result, indent=2))
    return result


if __name__ == "__main__":
    main()
