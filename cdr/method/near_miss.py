"""Near-miss scores of the car crops against the minority crops (NM1, NM2), and their cache
(docs/method.md, "Near-miss downsampling"). `balance_pool` keeps the cars with the highest
scores; `NearMissScorer` is the callable it takes."""

from __future__ import annotations

import hashlib
import logging
from pathlib import Path

import numpy as np
import torch

from cdr.errors import check_choice
from cdr.io import atomic_save_npy, cache_lock, stable_hash, verified, write_manifest
from cdr.method.ssim import CPU_BLOCK, KINDS, pairwise_scores

log = logging.getLogger(__name__)

#: the two near-miss variants, in the column order of `near_miss_table`
NEAR_MISS_STRATEGIES = ("nm1", "nm2")
#: [clean] Wang SSIM, keep the cars most like the minority; [authors] Monodepth2's
#: dissimilarity, keep the cars least like it (both: keep the highest scores)
NEAR_MISS_FLAVOURS = {"clean": "wang", "authors": "md2"}
#: neighbours per car in near-miss (the authors' KN); fewer when there are fewer minority crops
NEAR_MISS_KN = 10
#: bumped when the near-miss scores change, so cached scores made by older code are not reused
NEAR_MISS_CODE_VERSION = 2
#: (cars, minority crops, window positions) per step: the CPU's blocks are cdr.method.ssim.CPU_BLOCK;
#: the GPU wants large blocks
DEFAULT_CHUNKS = {"cpu": (*CPU_BLOCK, 1), "cuda": (2048, 4096, 8)}


def variant_column(variant: str) -> int:
    """The column of a near-miss variant in `near_miss_table`."""
    return NEAR_MISS_STRATEGIES.index(check_choice("sampling.strategy", variant,
                                                   NEAR_MISS_STRATEGIES))

def near_miss_table(car_crops, minority_crops, flavour: str, *, kn: int = NEAR_MISS_KN,
                    car_chunk: int | None = None, minority_chunk: int | None = None,
                    device: torch.device | str = "cpu", progress: bool = True) -> np.ndarray:
    """NM1 and NM2 scores of every car at once (one pass over the pairs): float32 (M, 2).

    Each car is scored against every minority crop (uint8 or float (·, 3, H, W)); column 0
    (NM1) is the mean of its KN nearest, column 1 (NM2) of its KN farthest, KN = min(kn,
    minority count). [clean] Wang SSIM: nearest = most similar; [authors] Monodepth2's
    dissimilarity: nearest = the smallest values. Either way the keep rule takes the
    highest scores — the cars most like the minority [clean], least like it [authors]."""
    kind = KINDS[NEAR_MISS_FLAVOURS[check_choice("protocol.near_miss", flavour,
                                            tuple(NEAR_MISS_FLAVOURS))]]
    if not len(minority_crops):
        raise ValueError("near-miss needs at least one minority crop")
    if kn < 1:
        raise ValueError(f"near-miss KN must be >= 1; got {kn}")
    device = torch.device(device)
    default_cars, default_minority, positions = DEFAULT_CHUNKS.get(device.type,
                                                                   DEFAULT_CHUNKS["cpu"])
    kn = min(kn, len(minority_crops))
    scores = pairwise_scores(car_crops, minority_crops, kind.name,
                             a_chunk=car_chunk or default_cars,
                             b_chunk=minority_chunk or default_minority,
                             position_chunk=positions, device=device, progress=progress)
    nearest = scores.topk(kn, dim=1, largest=kind.similarity).values.mean(dim=1)
    farthest = scores.topk(kn, dim=1, largest=not kind.similarity).values.mean(dim=1)
    return torch.stack([nearest, farthest], 1).cpu().numpy()


def _content_hash(array: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(array).tobytes()).hexdigest()[:16]


class NearMissScorer:
    """The `near_miss` callable of `balance_pool`: scores pool rows of `crops` (uint8 (N, 3,
    H, W), the crop cache), caching the NM1/NM2 table of each (cars, minority) request as
    .npy in `cache_dir` (beside the crop cache). The key holds everything the scores depend
    on: the bytes of the car and minority crops in order, flavour, KN, the code version and
    the device type (GPU and CPU round differently); a file lock lets parallel jobs wait for
    the first instead of computing the same table twice."""

    def __init__(self, crops, flavour: str, *, kn: int = NEAR_MISS_KN,
                 cache_dir: str | Path | None = None, device: torch.device | str = "cpu",
                 car_chunk: int | None = None, minority_chunk: int | None = None,
                 progress: bool = True):
        self.crops = crops
        self.flavour = check_choice("protocol.near_miss", flavour, tuple(NEAR_MISS_FLAVOURS))
        self.kn = kn
        self.cache_dir = Path(cache_dir) if cache_dir is not None else None
        self.device = torch.device(device)
        self.chunks = dict(car_chunk=car_chunk, minority_chunk=minority_chunk)
        self.progress = progress

    def cache_path(self, car_crops: np.ndarray, minority_crops: np.ndarray) -> Path:
        key = stable_hash({"what": "near_miss", "version": NEAR_MISS_CODE_VERSION,
                           "flavour": self.flavour, "kn": min(self.kn, len(minority_crops)),
                           "cars": _content_hash(car_crops),
                           "minority": _content_hash(minority_crops),
                           "shape": list(np.shape(car_crops)[1:]),
                           "device": self.device.type})
        return self.cache_dir / f"near_miss_{self.flavour}_{key}.npy"

    def table(self, car_rows: np.ndarray, minority_rows: np.ndarray) -> np.ndarray:
        car_crops = np.asarray(self.crops[np.asarray(car_rows)])
        minority_crops = np.asarray(self.crops[np.asarray(minority_rows)])

        def compute() -> np.ndarray:
            return near_miss_table(car_crops, minority_crops, self.flavour, kn=self.kn,
                                   device=self.device, progress=self.progress, **self.chunks)

        if self.cache_dir is None:
            return compute()
        path = self.cache_path(car_crops, minority_crops)
        path.parent.mkdir(parents=True, exist_ok=True)
        manifest = f"{path.name}.manifest.json"
        with cache_lock(f"{path}.lock", "the near-miss scores"):
            if path.is_file():
                problem = verified(path.parent, [path.name], manifest)
                if problem is None:
                    log.info("near-miss scores from %s", path)
                    return np.load(path)
                log.warning("%s: %s; the near-miss scores are computed again", path, problem)
            log.info("near-miss: %d cars x %d minority crops (%s) -> %s", len(car_crops),
                     len(minority_crops), self.flavour, path)
            table = compute()
            atomic_save_npy(path, table)
            write_manifest(path.parent, [path.name], manifest)
        return table

    def __call__(self, car_rows: np.ndarray, minority_rows: np.ndarray,
                 variant: str) -> np.ndarray:
        return self.table(car_rows, minority_rows)[:, variant_column(variant)]
