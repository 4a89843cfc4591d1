"""A paper-protocol run with the fast path against the exact path, in one process.

    python -m cdr.bench.fast_path [--data synthetic_demo] [--majority-size 1500] [--views 8]
                                  [--threads 2] [--exact-epochs 1]

Runs (1) a whole training run (early stopping, protocol=authors, ConvNeXt-Small frozen with
random weights — the cost of the ImageNet weights without the download) on the fast path with
`aug_views` stored views, feature store build included, and (2) the exact path (crops ->
backbone every step) for `--exact-epochs` epochs, and extrapolates (2) to the number of
epochs (1) ran. Prints wall times, samples/s of both, the per-epoch ratio (target >= 20) and
the fast path against the authors' loop's 51 samples/s (target >= 100x), and the store's build
time and size."""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

from hydra import compose, initialize_config_dir

from cdr import PROJECT_ROOT
from cdr.experiment.run import run

AUTHORS_LOOP_SAMPLES_PER_S = 51.0


def _run(overrides: list[str], out: Path) -> dict:
    with initialize_config_dir(config_dir=str(PROJECT_ROOT / "conf"), version_base="1.3"):
        cfg = compose("train", overrides=[*overrides, f"paths.output_dir={out}"])
    run(cfg)
    return json.loads((out / "metrics.json").read_text())["run"]


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="synthetic_demo")
    ap.add_argument("--majority-size", type=int, default=1500)
    ap.add_argument("--views", type=int, default=8)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--exact-epochs", type=int, default=1)
    ap.add_argument("--cache-dir", default=None, help="default: the project's cache/")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    common = [f"data={args.data}", "protocol=authors", "backbone=convnext_small",
              "backbone.pretrained=false", f"sampling.majority_size={args.majority_size}",
              f"threads={args.threads}", "logger=none", "trainer.enable_progress_bar=false"]
    if args.cache_dir:
        common.append(f"paths.cache_dir={args.cache_dir}")
    with tempfile.TemporaryDirectory() as tmp:
        fast = _run([*common, "fast_path=true", f"aug_views={args.views}"], Path(tmp) / "fast")
        exact = _run([*common, f"trainer.max_epochs={args.exact_epochs}"],
                     Path(tmp) / "exact")
    ft, et = fast["timings"], exact["timings"]
    store = ft["feature_store"]
    exact_run_s = ft["epochs"] * ft["train_samples_per_epoch"] / et["train_samples_per_s"]
    result = {
        "data": args.data, "views": args.views, "threads": args.threads,
        "epochs": ft["epochs"], "train_samples_per_epoch": ft["train_samples_per_epoch"],
        "fast": {"wall_s": fast["wall_time_s"], "feature_store_s": ft["feature_store_s"],
                 "store_built": store["built"], "store_bytes": store["bytes"],
                 "fit_s": ft["fit_s"], "samples_per_s": ft["train_samples_per_s"]},
        "exact": {"samples_per_s": et["train_samples_per_s"], "epochs_measured": et["epochs"],
                  "run_s_extrapolated": exact_run_s},
        "ratio_per_epoch": ft["train_samples_per_s"] / et["train_samples_per_s"],
        "ratio_to_authors_loop": ft["train_samples_per_s"] / AUTHORS_LOOP_SAMPLES_PER_S}
    print(f"{args.data}: {ft['epochs']} epochs of {ft['train_samples_per_epoch']} training "
          f"samples (early stopping), {args.threads} threads\n"
          f"fast path   total {fast['wall_time_s']:8.1f} s (feature store "
          f"{'built' if store['built'] else 'loaded'} in {ft['feature_store_s']:.1f} s, fit "
          f"{ft['fit_s']:.1f} s), "
          f"{ft['train_samples_per_s']:9.0f} samples/s\n"
          f"exact path  {et['train_samples_per_s']:9.1f} samples/s over {et['epochs']} epoch(s);"
          f" the whole run extrapolated: {exact_run_s:.0f} s\n"
          f"per epoch   {result['ratio_per_epoch']:8.0f}x faster (target >= 20)\n"
          f"vs the authors' loop (51 samples/s): {result['ratio_to_authors_loop']:.0f}x "
          "(target >= 100)\n"
          f"feature store: {store['bytes'] / 2**20:.1f} MiB in memory ({store['path']})")
    if args.json:
        args.json.write_text(json.dumps(result, indent=2))
    return result


if __name__ == "__main__":
    main()
