"""Training throughput of the exact path against its data side, in one run.

    python -m cdr.bench.train_step [--batch 512] [--steps 3] [--threads 2] [--backbone convnext_small]

Measures, alternating and after a warm-up, the median of repeats:
(a) the model step alone on random tensors of the training batch's shape (crops -> frozen
    ConvNeXt -> regression block -> decoder -> WKLD -> backward -> Adam step);
(b) the full exact path: the DataModule's training loader (crops in memory, half of them
    minority samples, augmentation on, as after the paper's oversampling) feeding (a);
(c) the loader alone, augmentation included.
It prints samples/s of each, the data side's share of the full step ((b) - (a)) / (b)
(target < 10 %) and loader batches/s over model steps/s (target >= 10)."""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import numpy as np
import torch

from cdr.classes import MAJORITY_CLASS
from cdr.method.balancing import SamplingSpec
from cdr.method.protocol import ProtocolSpec
from cdr.training.batch import Batch
from cdr.training.datamodule import CDRDataModule, EpochBatches, EpochOrder, RowsDataset
from cdr.training.module import CDRModule

CROP = {"cfactor": 0.3, "rfactor": 2.0, "filter": "bicubic_aa", "padding": "authors",
        "box_norm": "nominal"}


def synthetic_rows(n: int, seed: int = 0) -> tuple[dict[str, torch.Tensor], torch.Tensor]:
    """Metadata and uint8 crops of n objects, half of them minority classes."""
    g = torch.Generator().manual_seed(seed)
    x1 = torch.randint(0, 1100, (n,), generator=g).float()
    y1 = torch.randint(100, 250, (n,), generator=g).float()
    wh = torch.randint(20, 120, (n, 2), generator=g).float()
    minority = torch.tensor([0, 1, 3, 4, 5, 6])[torch.randint(0, 6, (n,), generator=g)]
    cls = torch.where(torch.arange(n) % 2 == 0, MAJORITY_CLASS, minority)
    meta = {"box": torch.stack([x1, y1, x1 + wh[:, 0], y1 + wh[:, 1]], 1),
            "frame_size": torch.tensor([[1242, 375]]).expand(n, 2).clone(),
            "fx": torch.full((n,), 721.5), "fy": torch.full((n,), 721.5), "cls": cls,
            "distance": torch.rand(n, generator=g) * 70 + 5,
            "baseline": torch.rand(n, generator=g) * 70 + 5, "object_id": torch.arange(n)}
    crops = torch.randint(0, 256, (n, 3, 58, 58), dtype=torch.uint8, generator=g)
    return meta, crops


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=512)
    ap.add_argument("--steps", type=int, default=3, help="timed repeats of each measurement")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--backbone", default="convnext_small")
    ap.add_argument("--train-mode", default="authors", choices=["authors", "eval"])
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    n = args.batch * (args.steps + 2)
    meta, crops = synthetic_rows(n)
    rows = np.arange(n)
    dataset = RowsDataset(meta, rows, crops=crops, augment=(meta["cls"] != MAJORITY_CLASS).numpy())
    loader = torch.utils.data.DataLoader(
        dataset, batch_sampler=EpochBatches(EpochOrder(n, True, 0), args.batch),
        collate_fn=lambda b: b)
    model = CDRModule(backbone={"name": args.backbone, "freeze": True,
                                "train_mode": args.train_mode}, crop=CROP,
                      class_weights=[1.0] * 7)
    # the DataModule's augmentation hook (it needs nothing but the seed)
    augment = CDRDataModule(None, ProtocolSpec(), SamplingSpec(), seed=0).on_after_batch_transfer
    optimizer = model.configure_optimizers()
    model.train()

    def step(batch: Batch) -> None:
        optimizer.zero_grad(set_to_none=True)
        loss, _, _ = model.model_step(batch)
        loss.backward()
        optimizer.step()

    def fetch(it) -> Batch:
        return augment(next(it), 0)

    random_batch = Batch(**{k: v[:args.batch] for k, v in meta.items()},
                         crops=torch.randint(0, 256, (args.batch, 3, 58, 58), dtype=torch.uint8))
    times = {"model_step": [], "full_step": [], "loader": []}
    it = iter(loader)
    step(random_batch)  # warm-up
    fetch(it)
    for _ in range(args.steps):
        t0 = time.perf_counter()
        step(random_batch)
        times["model_step"].append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        step(fetch(it))
        times["full_step"].append(time.perf_counter() - t0)
        it_loader = iter(loader)
        t0 = time.perf_counter()
        fetch(it_loader)
        times["loader"].append(time.perf_counter() - t0)
    med = {k: statistics.median(v) for k, v in times.items()}
    result = {
        "batch": args.batch, "threads": args.threads, "backbone": args.backbone,
        "train_mode": args.train_mode,
        "samples_per_s": {k: args.batch / v for k, v in med.items()},
        "data_share_of_full_step": max(0.0, (med["full_step"] - med["model_step"])
                                       / med["full_step"]),
        "loader_batches_per_s_over_steps_per_s": med["model_step"] / med["loader"]}
    s = result["samples_per_s"]
    print(f"batch {args.batch}, {args.threads} threads, {args.backbone} ({args.train_mode})\n"
          f"model step alone   {s['model_step']:9.1f} samples/s\n"
          f"full exact path    {s['full_step']:9.1f} samples/s\n"
          f"loader alone       {s['loader']:9.1f} samples/s (augmentation on)\n"
          f"data side share    {100 * result['data_share_of_full_step']:8.1f} % (target < 10 %)\n"
          f"loader / step      {result['loader_batches_per_s_over_steps_per_s']:8.1f}x "
          "(target >= 10)")
    if args.json:
        args.json.write_text(json.dumps(result, indent=2))
    return result


if __name__ == "__main__":
    main()
