"""The prepared data set's folders: the object table's (`table-<key>`) and, inside it, one crop
folder per crop spec (`crops-<key>`). What each holds, its check against its manifest
whenever it is opened, and the crop arrays."""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path

import numpy as np

from cdr.data.crops import CropSpec
from cdr.data.memo import FileMemo, checked_whole
from cdr.data.pool import map_frames
from cdr.data.process import crop_image_boxes
from cdr.data.readers import read_image_rgb
from cdr.data.spec import DataSpec
from cdr.data.table import ObjectTable, read_table
from cdr.io import (
    MANIFEST,
    atomic_save_npy,
    atomic_write_json,
    file_hash,
    manifest_problem,
    read_manifest,
    stable_hash,
    verified,
    write_manifest,
)

log = logging.getLogger(__name__)

#: a table folder's files and a crop folder's, each folder checked against its manifest
TABLE_FILES = ("objects.csv", "summary.json", "summary.txt")
CROP_FILES = ("crops_pool.npy", "crops_test.npy", "done.json")

#: tables read in this process (a KITTI-sized one is some 40 MB of Python objects)
_TABLES = FileMemo(max_entries=2)


@dataclass
class Prepared:
    """A prepared data set: the object table and the crops of one crop spec."""
    root: Path
    table_dir: Path
    table_path: Path
    summary: dict
    crop_spec: CropSpec
    crops_dir: Path
    #: whether this call built the table (False: another run had, and it was reused)
    built: bool = False
    #: the frames this call read and processed (new or changed inputs; the rest were reused)
    frames_processed: list[str] = field(default_factory=list)
    #: the indices of the chunks (CHUNK_FRAMES frames each) this call wrote
    chunks_written: list[int] = field(default_factory=list)

    def crops_path(self, source_split: str) -> Path:
        return self.crops_dir / f"crops_{source_split}.npy"

    def load_table(self) -> ObjectTable:
        """The table's columns, read once in this process while the file is unchanged; each
        call gets its own arrays."""
        table = _TABLES.get(str(self.table_path), (self.table_path,),
                            partial(read_table, self.table_path))
        return ObjectTable({name: column.copy() for name, column in table.items()})

    def load_crops(self, source_split: str, mmap: bool = False) -> np.ndarray:
        return np.load(self.crops_path(source_split), mmap_mode="r" if mmap else None)


def crop_key(table_hash: str, crop: CropSpec) -> str:
    """The crop folder's key: the table's content hash (`file_hash`, 16 hex digits) and the
    crop spec."""
    return stable_hash({"table": table_hash, "crop": crop.as_dict()})


def recorded_hash(folder: Path, name: str) -> str:
    """The content hash of `name` as `file_hash` gives it, from the folder's manifest: for a
    folder just checked whole, the file's own hash without reading the file again (hashed
    where the manifest does not record it)."""
    record = read_manifest(folder).get(name)
    return record["sha256"][:16] if record else file_hash(folder / name)


def damaged(folder: Path, what: str, names: tuple[str, ...] = TABLE_FILES,
            structure: bool = False) -> str | None:
    """Why `folder` must be built: None when it is whole (its manifest matches), "new" when
    nothing was built there yet, else the reason, said in one line (it is rebuilt, never
    used). With `structure`, a folder written whole before manifests existed is checked by
    structure and kept (`verified`: the crop folders); else it is rebuilt (the table
    folders, from the saved frame results)."""
    if not folder.is_dir() or not any(p.name != ".lock" for p in folder.iterdir()):
        return "new"
    check = partial(verified, folder, names) if structure else partial(manifest_problem, folder)
    problem = checked_whole(folder, names, MANIFEST, check)
    if problem:
        log.warning("%s: %s; %s built again", folder, problem, what)
    return problem


def write_crops(crops_dir: Path, crop: CropSpec, crops_by_split: dict) -> None:
    crops_dir.mkdir(exist_ok=True)
    empty = np.zeros((0, 3, crop.side, crop.side), dtype=np.uint8)
    counts = {}
    for split, arrs in crops_by_split.items():
        arr = np.stack(arrs) if arrs else empty
        atomic_save_npy(crops_dir / f"crops_{split}.npy", arr)
        counts[split] = len(arr)
    atomic_write_json(crops_dir / "done.json", {"crop": crop.as_dict(), "counts": counts})
    write_manifest(crops_dir, CROP_FILES)


def build_crops(spec: DataSpec, crop: CropSpec, table_path: Path, crops_dir: Path) -> None:
    """Crops of an existing table for another crop spec (decodes each frame once)."""
    table = read_table(table_path)
    frames: dict[str, list[int]] = {}
    for i, image in enumerate(table["image"]):
        frames.setdefault(image, []).append(i)
    items = [(image, [tuple(int(table[c][i]) for c in ("x1", "y1", "x2", "y2")) for i in idx])
             for image, idx in frames.items()]
    out = [None] * len(table)
    results = map_frames(partial(_crop_item, str(spec.root), crop), items, spec.num_workers,
                         f"crops {spec.name}")
    for idx, crops in zip(frames.values(), results):
        for i, c in zip(idx, crops):
            out[i] = c
    by_split = {"pool": [], "test": []}
    for i, split in enumerate(table["source_split"]):
        by_split[split].append(out[i])
    write_crops(crops_dir, crop, by_split)


def _crop_item(root: str, crop: CropSpec, item) -> np.ndarray:
    image, boxes = item
    return crop_image_boxes(read_image_rgb(Path(root) / image), boxes, crop)
