"""The batch format shared by the DataModule and the LightningModule.

A batch holds either crops (uint8, or float in [0, 1] after augmentation) or precomputed
backbone features (the fast path), or neither for a head that takes the box inputs alone,
plus everything the decoder, the losses and the metrics
need. Boxes are in the frame's own pixels; normalisation happens in the model, so a batch
means the same under both protocols."""

from __future__ import annotations

from dataclasses import dataclass, fields, replace

import torch

#: the metadata columns every batch carries, with their dtypes
META_DTYPES = {
    "box": torch.float32,  # (B, 4) x1, y1, x2, y2 in pixels
    "frame_size": torch.int64,  # (B, 2) frame width, height in pixels
    "fx": torch.float32,  # (B,) focal length along x, pixels
    "fy": torch.float32,  # (B,) focal length along y, pixels
    "cls": torch.int64,  # (B,) class id 0..6
    "distance": torch.float32,  # (B,) ground truth, metres
    "baseline": torch.float32,  # (B,) Monodepth2 distance, metres; NaN where there is none
    "object_id": torch.int64,  # (B,) row of the object table
}


@dataclass
class Batch:
    box: torch.Tensor
    frame_size: torch.Tensor
    fx: torch.Tensor
    fy: torch.Tensor
    cls: torch.Tensor
    distance: torch.Tensor
    baseline: torch.Tensor
    object_id: torch.Tensor
    #: (B, 3, S, S) uint8, or float in [0, 1] once augmented; None on the fast path
    crops: torch.Tensor | None = None
    #: (B, C) backbone features (fast path); None when crops are given. Neither: for a head
    #: that takes the box inputs alone (model.image_features=false)
    features: torch.Tensor | None = None
    #: (B,) bool: rows the training augmentation may change (minority-class training samples)
    augment: torch.Tensor | None = None
    #: the epoch and batch index this batch was drawn for: seeds of its random draws
    epoch: int = 0
    batch_index: int = 0
    #: under data parallelism a batch is one process's share (rows start::step) of a global
    #: batch of `drawn_for` rows; random draws are made for the global batch (0: this batch)
    drawn_for: int = 0
    share_start: int = 0
    share_step: int = 1

    def __post_init__(self):
        if self.crops is not None and self.features is not None:
            raise ValueError("a batch holds crops or features, not both")

    def __len__(self) -> int:
        return len(self.cls)

    def to(self, device, non_blocking: bool = False) -> Batch:
        moved = {f.name: getattr(self, f.name) for f in fields(self)}
        for name, value in moved.items():
            if isinstance(value, torch.Tensor):
                moved[name] = value.to(device, non_blocking=non_blocking)
        return Batch(**moved)

    def pin_memory(self) -> Batch:
        """Called by the DataLoader with pin_memory=True."""
        return replace(self, **{f.name: getattr(self, f.name).pin_memory() for f in fields(self)
                                if isinstance(getattr(self, f.name), torch.Tensor)})

    def replace(self, **changes) -> Batch:
        return replace(self, **changes)

    @property
    def share(self) -> slice:
        return slice(self.share_start, None, self.share_step)


def make_batch(meta: dict[str, torch.Tensor], index: torch.Tensor, **inputs) -> Batch:
    """Rows `index` of a table of metadata tensors (keys of META_DTYPES) as a Batch;
    `inputs` are crops=/features=/augment= and the draw fields (epoch=, batch_index= ...)."""
    return Batch(**{name: meta[name][index] for name in META_DTYPES}, **inputs)


def meta_from_table(table) -> dict[str, torch.Tensor]:
    """The metadata tensors of an object table (cdr.data.table.ObjectTable)."""
    box = torch.tensor(list(zip(table["x1"], table["y1"], table["x2"], table["y2"])),
                       dtype=META_DTYPES["box"]).reshape(-1, 4)
    frame_size = torch.tensor(list(zip(table["width"], table["height"])),
                              dtype=META_DTYPES["frame_size"]).reshape(-1, 2)
    return {
        "box": box, "frame_size": frame_size,
        "fx": torch.as_tensor(table["fx"], dtype=META_DTYPES["fx"]),
        "fy": torch.as_tensor(table["fy"], dtype=META_DTYPES["fy"]),
        "cls": torch.as_tensor(table["cls"], dtype=META_DTYPES["cls"]),
        "distance": torch.as_tensor(table["distance"], dtype=META_DTYPES["distance"]),
        "baseline": torch.as_tensor(table["baseline"], dtype=META_DTYPES["baseline"]),
        "object_id": torch.as_tensor(table["object_id"], dtype=META_DTYPES["object_id"]),
    }
