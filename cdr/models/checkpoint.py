"""Checkpoint files read back: a run folder resolved to the checkpoint its test results come
from, a file checked to be a whole CDR checkpoint, and the network rebuilt from it.

Below training and inference, so both load a model the same way: training through its
LightningModule (`cdr.training.module.load_module`, eval.py), prediction as the plain
network (`load_net`, no Lightning)."""

from __future__ import annotations

import json
import logging
import os
import pickle
import zipfile
from pathlib import Path

import torch

from cdr.data.crops import CropSpec
from cdr.errors import DataError, UserError, load_failure
from cdr.io import file_hash
from cdr.models.backbone import Backbone, WeightsError, build_backbone
from cdr.models.cdr import CDRNet

log = logging.getLogger(__name__)

#: the run folder's test results; its "run" entry names the checkpoint they come from
RUN_METRICS = "metrics.json"
#: where the network's parameters live in a checkpoint's state_dict (the module's `net`)
NET_PREFIX = "net."
BACKBONE_PREFIX = NET_PREFIX + "backbone."
#: the hyperparameters of CDRNet itself (missing ones, in older checkpoints, take its defaults)
NET_SETTINGS = ("decoder", "widths", "channels_last", "focal", "box_inputs", "image_features",
                "feature_dropout")
#: what torch.load and Lightning raise for a file that is not a (whole) checkpoint
UNREADABLE = (pickle.UnpicklingError, RuntimeError, KeyError, TypeError, ValueError, EOFError,
              OSError, AttributeError)


class BackboneMismatch(UserError, RuntimeError):
    """A checkpoint saved without its backbone met a backbone with other weights."""


def checkpoint_record(path: str | os.PathLike) -> dict:
    """What metrics.json and run.json record of the checkpoint a test used."""
    return {"checkpoint": str(path), "checkpoint_sha256": file_hash(path, length=64)}


def tested_checkpoint(folder: Path) -> Path | None:
    """The checkpoint a run folder's metrics.json was computed from (where the folder was
    moved, found under its own checkpoints/ by name), or None without a record."""
    try:
        run = json.loads((folder / RUN_METRICS).read_text(encoding="utf-8"))["run"]
        recorded = Path(run["checkpoint"])
    except (OSError, ValueError, KeyError, TypeError):
        return None
    for path in (recorded, folder / "checkpoints" / recorded.name):
        if path.is_file():
            if run.get("checkpoint_sha256") not in (None, file_hash(path, length=64)):
                log.warning("%s changed after %s was computed from it (the run was resumed "
                            "or is training again)", path, folder / RUN_METRICS)
            return path
    raise DataError(folder / RUN_METRICS, f"names {recorded}, which is missing",
                    "missing_checkpoint")


def resolve_checkpoint(path: str | os.PathLike) -> Path:
    """A checkpoint file, or a run folder's: the one its metrics.json was computed from,
    else checkpoints/best.ckpt, else last.ckpt (a run not yet tested). Says which it took."""
    path = Path(path)
    if path.is_dir():
        tested = tested_checkpoint(path)
        found = [tested] if tested else [path / "checkpoints" / name for name in
                                         ("best.ckpt", "last.ckpt")
                                         if (path / "checkpoints" / name).is_file()]
        if not found:
            raise DataError(path, "run folder has no checkpoints/best.ckpt or last.ckpt",
                            "missing_checkpoint")
        log.info("run folder %s: checkpoint %s (%s)", path, found[0],
                 f"the one its {RUN_METRICS} was computed from" if tested
                 else f"no {RUN_METRICS} yet")
        return found[0]
    if not path.is_file():
        raise DataError(path, "checkpoint file is missing", "missing_checkpoint")
    return path


def read_checkpoint(path: str | os.PathLike) -> dict:
    """A checkpoint file's content (tensors memory-mapped); a truncated or foreign file is a
    DataError naming it."""
    try:
        content = torch.load(path, map_location="cpu", mmap=True, weights_only=True)
    except UNREADABLE:
        try:  # read without mmap, whose own errors ("Invalid argument") say less
            content = torch.load(path, map_location="cpu", weights_only=True)
        except UNREADABLE as err:
            if _is_cut_archive(path):
                raise DataError(path, f"a truncated or damaged checkpoint ({os.path.getsize(path)} "
                                "bytes, its zip archive has no end record)",
                                "bad_checkpoint") from None
            raise DataError(path, f"not a CDR checkpoint ({load_failure(err)})",
                            "bad_checkpoint") from None
    if not isinstance(content, dict) or "state_dict" not in content:
        raise DataError(path, "not a CDR checkpoint (no state_dict)", "bad_checkpoint")
    return content


def _is_cut_archive(path: str | os.PathLike) -> bool:
    """A file that starts as a zip archive (torch.save's format) but is no whole one."""
    with open(path, "rb") as f:
        return f.read(4) == b"PK\x03\x04" and not zipfile.is_zipfile(path)


def build_net(hparams: dict) -> CDRNet:
    """The network of a CDRModule's hyperparameters (training builds it so, and prediction
    from a checkpoint's). The backbone owns its input normalisation: `normalize` (the
    protocol's) asks a ConvNeXt for ImageNet's; an EfficientNet-Lite always takes TF-Lite's."""
    backbone = build_backbone(**dict(hparams["backbone"]),
                              normalize=bool(hparams.get("normalize", False)))
    return CDRNet(backbone, crop=CropSpec.from_dict(hparams["crop"]),
                  **{key: hparams[key] for key in NET_SETTINGS if key in hparams})


def attach_backbone(checkpoint: dict, backbone: Backbone) -> None:
    """A checkpoint that stores its frozen backbone by identity (weights hash and source) gets
    the weights of `backbone`, built from its settings, after checking they are the same."""
    info = checkpoint.get("cdr", {}).get("backbone", {})
    if info.get("saved", True):
        return
    if backbone.weights_hash != info["weights_hash"]:
        raise BackboneMismatch(
            f"checkpoint was trained on backbone weights {info['weights_hash']} "
            f"({info['source']}), but the backbone built here has {backbone.weights_hash} "
            f"({backbone.source}); pass the same weights")
    for key, value in backbone.state_dict().items():
        checkpoint["state_dict"][BACKBONE_PREFIX + key] = value


def load_net(path: str | os.PathLike) -> tuple[CDRNet, dict]:
    """The network of a checkpoint file, in eval mode on the CPU, and the checkpoint's content
    (`read_checkpoint`); any reason it cannot be loaded is a one-line DataError naming the
    file."""
    checkpoint = read_checkpoint(path)
    hparams = dict(checkpoint.get("hyper_parameters") or {})
    try:
        net = build_net(hparams)
        attach_backbone(checkpoint, net.backbone)
        net.load_state_dict({key[len(NET_PREFIX):]: value
                             for key, value in checkpoint["state_dict"].items()
                             if key.startswith(NET_PREFIX)})
    except (WeightsError, BackboneMismatch) as err:
        raise DataError(path, f"backbone: {err}", "bad_backbone") from None
    except UNREADABLE as err:
        raise DataError(path, f"not a CDR checkpoint ({load_failure(err)})",
                        "bad_checkpoint") from None
    return net.eval(), checkpoint
