"""Data preparation: frames -> object table (ground truth, boxes, baseline) -> crop cache.

`prepare(spec)` is the whole step; the CLI `prepare.py` and `run(cfg)` call it. Frames are
spread over worker processes in chunks (`cdr.data.pool`, `cdr.data.process`); each finished
chunk is saved atomically under the cache folder, so an interrupted run resumes where it
stopped and ends with the same bytes as an uninterrupted one. The table and crops are built
once per cache key under a file lock: parallel jobs wait for the first and reuse its files.
Each folder's manifest (cdr.io) is checked whenever it is reused (`cdr.data.cache`): a
damaged or missing file is said in one line and rebuilt.

The table's key covers the settings (`cdr.data.spec`) and every frame's inputs: its role and
the identity of each file it is read from (size and modification time of images, scans and
Monodepth2 outputs; the content hash of the small text files: calibration, labels,
detections). A changed, added or removed file gives a new key; the new table is assembled
from the saved results of the unchanged frames, and only the frames whose inputs changed are
read again. Within one process (a sweep's jobs) a frame whose files are unchanged is not
looked for or hashed again (`FrameInputs`)."""

from __future__ import annotations

import json
import logging
import os
import pickle
import sys
from functools import partial
from pathlib import Path

from cdr.data import layouts
from cdr.data.cache import (
    CROP_FILES,
    TABLE_FILES,
    Prepared,
    build_crops,
    crop_key,
    damaged,
    recorded_hash,
    write_crops,
)
from cdr.data.crops import CropSpec
from cdr.data.pool import map_frames
from cdr.data.process import FrameInputs, FrameResult, process_frame
from cdr.data.report import format_summary, frame_problems, report_reused, summary
from cdr.data.spec import DataSpec
from cdr.data.table import write_table
from cdr.errors import DataError
from cdr.io import (
    atomic_path,
    atomic_write_json,
    atomic_write_text,
    cache_lock,
    file_hash,
    stable_hash,
    write_manifest,
)

# what other modules import from here; FrameResult also for the chunks saved before it moved
# to cdr.data.process, which name it by this module
__all__ = ["CHUNK_FRAMES", "DataSpec", "FrameResult", "Prepared", "map_frames", "prepare"]

log = logging.getLogger(__name__)

#: frames per resumable chunk
CHUNK_FRAMES = 64


def prepare(spec: DataSpec, crop: CropSpec) -> Prepared:
    """Build (or reuse) the object table and the crop cache of `spec` and `crop`.

    With `spec.strict`, any problem stops it with a DataError, the problems a reused table
    recorded when it was built included."""
    refs, list_report = layouts.list_frames(spec)
    settings = spec.settings_key()
    inputs = list(map(FrameInputs(spec), refs))
    key = stable_hash({"settings": settings, "frames": inputs, "lists": list_report})
    data_dir = Path(spec.cache_dir) / spec.name
    table_dir = data_dir / f"table-{key}"
    table_dir.mkdir(parents=True, exist_ok=True)
    # one lock per settings: the tables of one settings share the saved frame results
    with cache_lock(data_dir / f".lock-{settings}", f"the object table and crops of {spec.name}"):
        table_path = table_dir / "objects.csv"
        built = damaged(table_dir, "the object table is") is not None
        processed, written = [], []
        if built:
            parts_dir = data_dir / f"parts-{settings}-{stable_hash(crop.as_dict())}"
            processed, written = _build_table(spec, crop, refs, inputs, list_report, table_dir,
                                              parts_dir)
        table_summary = json.loads((table_dir / "summary.json").read_text())
        if not built:
            report_reused(table_dir, table_summary, spec.strict)
        # the table was just checked whole against its manifest: its recorded hash is its own
        crops_dir = table_dir / f"crops-{crop_key(recorded_hash(table_dir, 'objects.csv'), crop)}"
        if damaged(crops_dir, "the crops are", CROP_FILES, structure=True) is not None:
            build_crops(spec, crop, table_path, crops_dir)
    return Prepared(root=Path(spec.root), table_dir=table_dir, table_path=table_path,
                    summary=table_summary, crop_spec=crop, crops_dir=crops_dir, built=built,
                    frames_processed=processed, chunks_written=written)


def _load_chunk(path: Path) -> dict | None:
    """A saved chunk {"inputs": [frame input ids], "results": [FrameResult]}, or None when
    it cannot be read (it is then prepared again)."""
    try:
        chunk = pickle.loads(path.read_bytes())
    except (OSError, EOFError, AttributeError, ValueError, pickle.UnpicklingError) as err:
        log.warning("%s: unreadable saved chunk (%s); its frames are prepared again", path, err)
        return None
    return chunk if isinstance(chunk, dict) and "inputs" in chunk else None


def _saved_results(parts_dir: Path, ids: list[str]) -> tuple[dict[int, dict], dict]:
    """The saved chunks by index, and the saved result of every frame input id found in
    them. The versions the chunks replaced are read only when a frame of `ids` is in none
    of the chunks (a damaged file repaired back: its table is assembled again from them)."""
    saved = {int(p.stem): chunk for p in sorted(parts_dir.glob("*.pkl"))
             if p.stem.isdigit() and (chunk := _load_chunk(p)) is not None}
    known = {k: res for chunk in saved.values() for k, res in zip(chunk["inputs"],
                                                                  chunk["results"])}
    if any(k not in known for k in ids):
        wanted = set(ids)
        for path in sorted(parts_dir.glob("*.previous.pkl")):
            chunk = _load_chunk(path) or {"inputs": [], "results": []}
            known.update((k, res) for k, res in zip(chunk["inputs"], chunk["results"])
                         if k in wanted and k not in known)
    return saved, known


def _build_table(spec: DataSpec, crop: CropSpec, refs: list, inputs: list[dict],
                 list_report: dict, table_dir: Path, parts_dir: Path
                 ) -> tuple[list[str], list[int]]:
    """Assemble the table from the saved results of frames whose inputs are unchanged and
    fresh results of the others; returns (frames processed, chunks written).

    Chunk i is saved as `{i:05d}.pkl`; the version it replaced is kept as
    `{i:05d}.previous.pkl`, so that after a damaged file is repaired (its table reused as it
    was) the next change still finds the healthy results."""
    parts_dir.mkdir(parents=True, exist_ok=True)
    ids = [stable_hash(entry) for entry in inputs]
    chunks = [range(i, min(i + CHUNK_FRAMES, len(refs))) for i in range(0, len(refs),
                                                                        CHUNK_FRAMES)]
    saved, known = _saved_results(parts_dir, ids)
    todo = [j for j in range(len(refs)) if ids[j] not in known]
    if len(todo) < len(refs):
        shown = ", ".join(refs[j].frame_key for j in todo[:5]) + (", ..." if len(todo) > 5 else "")
        log.info("preparing %d of %d frames (new, changed or not yet done%s); reusing the "
                 "others' saved results", len(todo), len(refs), f": {shown}" if todo else "")
    fresh = map_frames(partial(process_frame, spec, crop), [refs[j] for j in todo],
                       spec.num_workers, f"prepare {spec.name}")
    results, written = [], []
    for i, chunk in enumerate(chunks):
        chunk_ids = [ids[j] for j in chunk]
        if i in saved and saved[i]["inputs"] == chunk_ids:
            part = saved[i]["results"]
        else:
            part = [known[k] if k in known else next(fresh) for k in chunk_ids]
            if i in saved:
                os.replace(parts_dir / f"{i:05d}.pkl", parts_dir / f"{i:05d}.previous.pkl")
            with atomic_path(parts_dir / f"{i:05d}.pkl") as tmp:
                tmp.write_bytes(pickle.dumps({"inputs": chunk_ids, "results": part},
                                             protocol=4))
            written.append(i)
        for res in part:
            _report(res, spec.strict)
        results += part
    for i in saved:
        if i >= len(chunks):  # frames removed: the chunk no longer exists
            (parts_dir / f"{i:05d}.pkl").unlink()
    _write_table(spec, crop, refs, list_report, results, table_dir)
    return [refs[j].frame_key for j in todo], written


def _report(res: FrameResult, strict: bool) -> None:
    """A frame's problems as the table is assembled: a warning each, or with `strict` a
    DataError at the first."""
    for reason, message in frame_problems(res):
        if strict:
            raise DataError(message.split(": ", 1)[0], message.split(": ", 1)[-1], reason)
        log.warning("%s", message)


def _write_table(spec: DataSpec, crop: CropSpec, refs: list, list_report: dict,
                 results: list[FrameResult], table_dir: Path) -> None:
    """The table folder of the frames' results: table, crops, summary and manifest."""
    rows, crops_by_split = [], {"pool": [], "test": []}
    for res in results:
        for row, crop_arr in zip(res.rows, res.crops if res.crops is not None else []):
            rows.append({**row, "object_id": len(rows)})
            crops_by_split[row["source_split"]].append(crop_arr)
    table_summary = summary(spec, crop, refs, list_report, results, rows)
    # the crops of this pass are written first; the table's rename is the commit point
    table_tmp = table_dir / "objects.csv.building"
    write_table(table_tmp, rows)
    write_crops(table_dir / f"crops-{crop_key(file_hash(table_tmp), crop)}", crop,
                crops_by_split)
    atomic_write_json(table_dir / "summary.json", table_summary)
    atomic_write_text(table_dir / "summary.txt", format_summary(table_summary))
    os.replace(table_tmp, table_dir / "objects.csv")
    write_manifest(table_dir, TABLE_FILES)
    print(format_summary(table_summary), file=sys.stderr)
