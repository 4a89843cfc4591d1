"""Generation speed of the synthetic world, in one run, and whether two versions write the
same bytes.

    python -m cdr.bench.synthetic [--preset synthetic_demo] [--frames 60] [--workers 2]
        [--against OLD_CHECKOUT] [--rounds 2]

Generates `--frames` frames of the preset (its every value but the frame count) into a
temporary folder with `--workers` processes and prints frames per second. With `--against`,
a checkout of another version (e.g. `git worktree add ../cdr-old <commit>`) generates the
same frame count in turns with this one (A B A B ...), so both figures see the same machine
load, and the ratio new / old is printed. Every run writes to the same path, and the
SHA-256 of every file it wrote is compared with the first run's: the last line says how many
files the runs wrote and how many differ (0: the versions write the same bytes). Before the
timed turns each checkout generates 2 frames untimed: that compiles and caches the
generator's compiled kernels (numba, once per checkout) and warms the file cache. Targets:
at least 4 frames/s on two cores for the demo preset, and output identical to the bit
against an older checkout."""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from cdr import PROJECT_ROOT

#: run in a fresh interpreter inside a checkout: generate, report frames/s as JSON
_GENERATE = """
import json, sys, time
from omegaconf import OmegaConf
try:
    from cdr.synthetic.presets import load_data_preset
except ModuleNotFoundError:  # an older checkout: the loader lived in the command line
    from cdr.synthetic.__main__ import load_data_preset
from cdr.synthetic.dataset import ensure_dataset
preset, frames, workers, root = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), sys.argv[4]
params = load_data_preset(preset).synthetic
OmegaConf.update(params, "frames", frames)
started = time.perf_counter()
ensure_dataset(root, params, workers)
seconds = time.perf_counter() - started
print(json.dumps({"version": int(params.get("version", 1)), "seconds": seconds,
                  "frames_per_s": frames / seconds}))
"""
WARMUP_FRAMES = 2


#: bookkeeping that differs between any two runs (it records the files' times): not compared
BOOKKEEPING = {"manifest.json"}


def file_hashes(root: Path) -> dict[str, str]:
    """SHA-256 of every file under root but the bookkeeping, by path relative to it."""
    return {str(f.relative_to(root)): hashlib.sha256(f.read_bytes()).hexdigest()
            for f in sorted(root.rglob("*")) if f.is_file() and f.name not in BOOKKEEPING}


def generate(checkout: Path, preset: str, frames: int, workers: int, root: Path) -> dict:
    """Time one generation of `frames` frames by the code in `checkout` into `root` (made
    anew); the result has the hashes of the files written."""
    shutil.rmtree(root, ignore_errors=True)
    proc = subprocess.run(
        [sys.executable, "-c", _GENERATE, preset, str(frames), str(workers), str(root)],
        cwd=checkout, env={**os.environ, "PYTHONPATH": str(checkout)},
        capture_output=True, text=True)
    if proc.returncode:
        raise SystemExit(f"generation in {checkout} failed: {proc.stderr.strip()[-800:]}")
    return {**json.loads(proc.stdout.strip().splitlines()[-1]), "hashes": file_hashes(root)}


def compare_outputs(runs: dict[str, list[dict]]) -> str:
    """One line: how many files the runs wrote and how many differ from the first run's."""
    results = [result for rs in runs.values() for result in rs]
    first = results[0]["hashes"]
    names = set().union(*(r["hashes"] for r in results))
    differ = sorted(k for k in names if any(r["hashes"].get(k) != first.get(k) for r in results))
    verdict = ("identical to the byte" if not differ else "NOT identical: "
               + ", ".join(differ[:5]) + (" ..." if len(differ) > 5 else ""))
    return (f"output: {len(results)} runs, {len(names)} files, {len(differ)} differ between "
            f"runs (or are missing in one): {verdict}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m cdr.bench.synthetic",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="synthetic_demo")
    parser.add_argument("--frames", type=int, default=60)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--against", type=Path, help="a checkout of another version")
    parser.add_argument("--rounds", type=int, default=2, help="turns per checkout")
    args = parser.parse_args(argv)
    checkouts = {"this": PROJECT_ROOT, **({"against": args.against.resolve()}
                                          if args.against else {})}
    runs: dict[str, list[dict]] = {name: [] for name in checkouts}
    with tempfile.TemporaryDirectory(prefix="cdr-bench-synthetic-") as tmp:
        root = Path(tmp) / "world"
        for checkout in checkouts.values():
            generate(checkout, args.preset, WARMUP_FRAMES, args.workers, root)
        for turn in range(args.rounds):
            for name, checkout in checkouts.items():
                result = generate(checkout, args.preset, args.frames, args.workers, root)
                runs[name].append(result)
                print(f"round {turn + 1} {name} (generator version {result['version']}): "
                      f"{args.frames} frames in {result['seconds']:.1f} s = "
                      f"{result['frames_per_s']:.2f} frames/s", flush=True)
    mean = {name: sum(r["frames_per_s"] for r in rs) / len(rs) for name, rs in runs.items()}
    report = {"preset": args.preset, "frames": args.frames, "workers": args.workers,
              "frames_per_s": mean}
    if "against" in mean:
        report["ratio_this_over_against"] = mean["this"] / mean["against"]
    print(json.dumps(report, indent=1))
    print(compare_outputs(runs))
    return 0


if __name__ == "__main__":
    sys.exit(main())
