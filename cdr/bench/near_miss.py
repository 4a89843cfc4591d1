"""Near-miss scoring time: every car crop against every minority crop (a brute force of
cars × minority SSIM pairs), for both flavours.

    python -m cdr.bench.near_miss [--cars 20000] [--minority 3000] [--device cpu]
                                  [--fraction 0.05] [--threads N] [--json PATH]

One pass gives NM1 and NM2 together (`near_miss_table`), so the time printed is that of
either variant and of both. The cost is linear in the number of cars, so `--fraction` times
that share of the cars against all minority crops and extrapolates to the full size (the
output says when it did). Time a few car chunks at least (1024 cars each on a CPU, e.g.
`--cars 26000 --minority 4060 --fraction 0.1`): the minority crops' patches are built once per
window row whatever the number of cars, so a much smaller share overstates the full time.
Crops are random 58×58 RGB uint8 (speed does not depend on their values)."""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import torch

from cdr.method.near_miss import DEFAULT_CHUNKS, NEAR_MISS_FLAVOURS, NEAR_MISS_KN, near_miss_table


def time_flavour(cars: torch.Tensor, minority: torch.Tensor, flavour: str, kn: int,
                 device: torch.device, car_chunk: int, minority_chunk: int,
                 progress: bool) -> tuple[float, float]:
    """(wall seconds, CPU seconds of this process) for the NM1/NM2 table of `cars` against
    `minority`. On a shared machine the wall time grows with the other jobs' load; the CPU
    time much less, so both are reported."""
    sync = torch.cuda.synchronize if device.type == "cuda" else (lambda: None)
    sync()
    start, start_cpu = time.perf_counter(), time.process_time()
    near_miss_table(cars, minority, flavour, kn=kn, car_chunk=car_chunk,
                    minority_chunk=minority_chunk, device=device, progress=progress)
    sync()
    return time.perf_counter() - start, time.process_time() - start_cpu


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cars", type=int, default=20_000)
    parser.add_argument("--minority", type=int, default=3_000)
    parser.add_argument("--side", type=int, default=58, help="crop side in pixels")
    parser.add_argument("--fraction", type=float, default=1.0,
                        help="share of the cars to time; the rest is extrapolated")
    parser.add_argument("--flavours", nargs="+", default=list(NEAR_MISS_FLAVOURS),
                        choices=list(NEAR_MISS_FLAVOURS))
    parser.add_argument("--kn", type=int, default=NEAR_MISS_KN)
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--car-chunk", type=int, help="cars per step (default: per device)")
    parser.add_argument("--minority-chunk", type=int, help="minority crops per step")
    parser.add_argument("--threads", type=int, default=os.cpu_count(),
                        help="CPU threads (default: all cores)")
    parser.add_argument("--progress", action="store_true", help="show the progress bar")
    parser.add_argument("--json", type=Path, help="also write the results here")
    args = parser.parse_args(argv)
    if not 0 < args.fraction <= 1:
        parser.error("--fraction must be in (0, 1]")

    torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    default_cars, default_minority, _ = DEFAULT_CHUNKS.get(device.type, DEFAULT_CHUNKS["cpu"])
    car_chunk = args.car_chunk or default_cars
    minority_chunk = args.minority_chunk or default_minority
    measured = max(1, round(args.fraction * args.cars))
    generator = torch.Generator().manual_seed(0)
    shape = (3, args.side, args.side)
    cars = torch.randint(0, 256, (measured, *shape), generator=generator, dtype=torch.uint8)
    minority = torch.randint(0, 256, (args.minority, *shape), generator=generator,
                             dtype=torch.uint8)
    where = torch.cuda.get_device_name(device) if device.type == "cuda" else platform.processor()
    print(f"near-miss: {args.cars} cars x {args.minority} minority crops "
          f"({args.side}x{args.side} RGB, KN {args.kn}) on {device} ({where or 'unknown CPU'}), "
          f"{args.threads} threads, chunks {car_chunk} x {minority_chunk}, "
          f"torch {torch.__version__}")
    if measured < args.cars:
        print(f"timing {measured} of the {args.cars} cars ({args.fraction:.1%}) against all "
              f"minority crops; the full time is extrapolated linearly in the cars")
    full_pairs = args.cars * args.minority
    rows = []
    for flavour in args.flavours:
        seconds, cpu_seconds = time_flavour(cars, minority, flavour, args.kn, device,
                                            car_chunk, minority_chunk, args.progress)
        pairs_per_s = measured * args.minority / seconds
        full_s = full_pairs / pairs_per_s
        rows.append(dict(flavour=flavour, kind=NEAR_MISS_FLAVOURS[flavour],
                         measured_cars=measured, measured_s=seconds, cpu_s=cpu_seconds,
                         pairs_per_s=pairs_per_s, full_pairs=full_pairs, full_s=full_s,
                         full_cpu_s=cpu_seconds * args.cars / measured,
                         extrapolated=measured < args.cars, load_average=os.getloadavg()))
        label = "extrapolated" if measured < args.cars else "measured"
        print(f"{flavour:<8} ({NEAR_MISS_FLAVOURS[flavour]} SSIM): {seconds:8.1f} s wall "
              f"({cpu_seconds:.1f} s CPU) for {measured * args.minority:.3g} pairs, "
              f"{pairs_per_s:,.0f} pairs/s; NM1/NM2 for {full_pairs:.3g} pairs: "
              f"{full_s:8.1f} s = {full_s / 60:.1f} min ({label}); load average "
              f"{os.getloadavg()[0]:.1f}", flush=True)
    if args.json:
        meta = dict(cars=args.cars, minority=args.minority, side=args.side, kn=args.kn,
                    device=str(device), device_name=where, threads=args.threads,
                    car_chunk=car_chunk, minority_chunk=minority_chunk,
                    torch=torch.__version__)
        args.json.write_text(json.dumps(dict(meta, results=rows), indent=1) + "\n")


if __name__ == "__main__":
    main()
