"""The LightningModule: the CDR network, its loss, optimiser and metrics (docs/method.md §14, §15, "Training and evaluation")."""

from __future__ import annotations

import os
from collections.abc import Sequence

import lightning as L
import torch

from cdr.classes import NUM_CLASSES, class_table
from cdr.errors import DataError, check_choice, load_failure
from cdr.method.losses import D_MAX, LOSS_FUNCTIONS, sigma_metres
from cdr.method.metrics import DistanceMetrics, metrics_from_rows, scalars
from cdr.method.prior import kitti_heights, prior_distance
from cdr.models.backbone import WeightsError
from cdr.models.cdr import DEFAULT_WIDTHS
from cdr.models.checkpoint import (
    BACKBONE_PREFIX,
    UNREADABLE,
    BackboneMismatch,
    attach_backbone,
    build_net,
    read_checkpoint,
    resolve_checkpoint,
)
from cdr.seeds import derived_seed
from cdr.training.batch import Batch


class CDRModule(L.LightningModule):
    """Everything here is a hyperparameter saved in the checkpoint, so a checkpoint rebuilds
    the model on its own (`CDRModule.load_from_checkpoint(path)`).

    backbone: keyword arguments of `cdr.models.backbone.build_backbone`.
    crop: CropSpec fields (cfactor, rfactor, filter, padding, box_norm, centre).
    class_weights: (7,) weights w_c, computed from the training data before the model is
        built (`cdr.method.losses.effective_number_weights`); kept in a buffer.
    save_backbone: "auto" saves the backbone's weights only when it is trained; a frozen
        backbone is stored as its identity (weights hash and source) and re-attached on load.
    focal: the decoder's focal lengths, "calib" (each frame's calibration) or "fixed" (the
        authors' 0.58, 1.92); checkpoints made before the switch existed load as "calib", what
        they were trained with.
    camera: the training data's normalised focal lengths {"fx_norm": f_x/W, "fy_norm": f_y/H}
        (medians), so prediction can warn about a camera with another field of view.
    prior_heights: the pinhole prior's per-class heights H_c fitted on the training split
        (cdr.method.prior.fit_heights), so every test — eval.py on another data set too — reports
        the prior of the model's own training data beside it (None: only KITTI's heights).
    """

    def __init__(self, backbone: dict, crop: dict, class_weights: Sequence[float],
                 decoder: str = "base", loss: str = "wkld",
                 widths: Sequence[int] = DEFAULT_WIDTHS, normalize: bool = False,
                 lr: float = 5e-4, save_backbone: bool | str = "auto",
                 channels_last: bool = True, protocol: str = "", beta: float | None = None,
                 seed: int = 0, camera: dict | None = None, focal: str = "calib",
                 prior_heights: Sequence[float] | None = None, box_inputs: bool = False,
                 image_features: bool = True, feature_dropout: float = 0.0):
        super().__init__()
        check_choice("loss", loss, sorted(LOSS_FUNCTIONS))
        if len(class_weights) != NUM_CLASSES:
            raise ValueError(f"class_weights: need {NUM_CLASSES} values, got {len(class_weights)}")
        if not lr > 0:
            raise ValueError(f"model.lr: must be > 0, got {lr}")
        if prior_heights is not None and len(prior_heights) != NUM_CLASSES:
            raise ValueError(f"prior_heights: need {NUM_CLASSES} values, got "
                             f"{len(prior_heights)}")
        self.save_hyperparameters(logger=False)
        self.net = build_net(self.hparams)
        self.register_buffer("class_weights", torch.tensor(list(class_weights),
                                                           dtype=torch.float32))
        self.loss_fn = LOSS_FUNCTIONS[loss]
        self.with_sigma = loss == "wkld"
        self.val_metrics = DistanceMetrics()
        self._test_rows: list[dict[str, torch.Tensor]] = []
        #: filled by the test epoch: the metrics dict and one row per test object
        self.test_results: dict | None = None
        self.test_predictions: dict[str, torch.Tensor] | None = None

    @property
    def saves_backbone(self) -> bool:
        if self.hparams.save_backbone == "auto":
            return not self.net.backbone.freeze
        return bool(self.hparams.save_backbone)

    # --- steps ------------------------------------------------------------------------------

    def forward(self, batch: Batch) -> tuple[torch.Tensor, torch.Tensor]:
        return self.net(batch.box, batch.frame_size, batch.fx, batch.fy, crops=batch.crops,
                        features=batch.features, cls=batch.cls)

    def model_step(self, batch: Batch):
        pred, alpha = self(batch)
        loss = self.loss_fn(pred, batch.distance, alpha, self.class_weights[batch.cls], D_MAX)
        return loss, pred, alpha

    def on_train_epoch_start(self):
        # stochastic depth (the authors' train-mode backbone) draws from torch's global
        # generator: seed it per epoch, so a run resumed at an epoch boundary draws the same
        torch.manual_seed(derived_seed(self.hparams.seed, self.current_epoch, 2))

    def training_step(self, batch: Batch, batch_idx: int):
        loss, _, _ = self.model_step(batch)
        n = len(batch)
        loss = _share_mean(loss, n)
        # synchronised: the epoch value is the mean over every process's samples
        self.log("train/loss", loss, on_step=True, on_epoch=True, prog_bar=True,
                 batch_size=n, sync_dist=True)
        if self.trainer.world_size == 1:
            return loss
        # DDP averages the processes' gradients, but their shares of a global batch can differ
        # in size (by one, and in the last batch): weighting each share's mean by its size
        # makes the step the global batch's mean, as in one process
        total = self.trainer.strategy.reduce(torch.tensor(float(n), device=loss.device),
                                             reduce_op="sum")
        return loss * (n * self.trainer.world_size / total)

    def validation_step(self, batch: Batch, batch_idx: int):
        loss, pred, _ = self.model_step(batch)
        # sync_dist: the epoch value is the mean over every process's samples (Lightning sums
        # the batch-size-weighted values and the batch sizes), as in one process
        self.log("val/loss", _share_mean(loss, len(batch)), on_epoch=True, prog_bar=True,
                 batch_size=len(batch), sync_dist=True)
        self.val_metrics.update(pred.detach(), batch.distance, batch.cls)

    def on_validation_epoch_end(self):
        results = self.val_metrics.compute()
        self.val_metrics.reset()
        if results["n"]:
            self.log("val/mae_weighted", results["mae_weighted"], prog_bar=True)
            self.log("val/mae_unweighted", results["mae_unweighted"])

    def test_step(self, batch: Batch, batch_idx: int):
        _, pred, alpha = self.model_step(batch)
        sigma = sigma_metres(alpha.detach(), D_MAX) if self.with_sigma else None
        self._test_rows.append({
            "object_id": batch.object_id, "cls": batch.cls, "distance": batch.distance,
            "prediction": pred.detach(), "baseline": batch.baseline,
            "sigma": sigma if sigma is not None else torch.full_like(pred, float("nan")),
            **self.priors(batch)})

    def priors(self, batch: Batch) -> dict[str, torch.Tensor]:
        """The pinhole priors of a batch's objects (cdr.method.prior): with the training heights
        (NaN when the model has none) and with KITTI's."""
        box_height = batch.box[:, 3] - batch.box[:, 1]
        heights = self.hparams.get("prior_heights")
        return {"prior": (prior_distance(heights, box_height, batch.fy, batch.cls)
                          if heights is not None
                          else torch.full_like(batch.distance, float("nan"))),
                "prior_kitti": prior_distance(kitti_heights(), box_height, batch.fy, batch.cls)}

    def on_test_epoch_start(self):
        self._test_rows = []

    def on_test_epoch_end(self):
        rows = {k: torch.cat([r[k] for r in self._test_rows]) for k in self._test_rows[0]}
        if self.trainer.world_size > 1:
            rows = self._gather_rows(rows)
        rows = {k: v.cpu() for k, v in rows.items()}
        results = metrics_from_rows(rows, self.with_sigma)
        for name, value in scalars(results, "test").items():
            self.log(name, float(value), rank_zero_only=True)
        self.test_results = results
        self.test_predictions = rows

    def _gather_rows(self, rows: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """Every process's test rows (its share of every batch), in object-id order as one
        process has them. all_gather needs tensors of one size, and the shares differ (by
        one, and in the last batch): each is padded to the longest and the padding dropped."""
        sizes = self.all_gather(torch.tensor(len(rows["object_id"]), device=self.device))
        longest = int(sizes.max())
        gathered = {}
        for key, value in rows.items():
            padded = torch.cat([value, value.new_zeros(longest - len(value))])
            every = self.all_gather(padded)
            gathered[key] = torch.cat([every[r, :int(size)] for r, size in enumerate(sizes)])
        order = torch.argsort(gathered["object_id"])
        return {key: value[order] for key, value in gathered.items()}

    def configure_optimizers(self):
        # only the trainable parameters: a frozen backbone is not handed to Adam
        return torch.optim.Adam(self.net.trainable_parameters(), lr=self.hparams.lr)

    # --- checkpoints ------------------------------------------------------------------------

    def on_save_checkpoint(self, checkpoint: dict) -> None:
        backbone = self.net.backbone
        checkpoint["cdr"] = {
            "class_table": class_table(), "net": self.net.describe(),
            "camera": dict(self.hparams.camera or {}),
            "backbone": {"weights_hash": backbone.weights_hash, "source": backbone.source,
                         "config": dict(self.hparams.backbone), "saved": self.saves_backbone}}
        if not self.saves_backbone:
            for key in [k for k in checkpoint["state_dict"] if k.startswith(BACKBONE_PREFIX)]:
                del checkpoint["state_dict"][key]

    def on_load_checkpoint(self, checkpoint: dict) -> None:
        attach_backbone(checkpoint, self.net.backbone)


def _share_mean(loss: torch.Tensor, n: int) -> torch.Tensor:
    """The mean loss of a process's share of a batch. Under DDP a global batch smaller than
    the number of processes leaves some an empty share, whose mean is NaN: it becomes 0, which
    weighs nothing (batch size 0, gradient weight 0) and still runs the backward pass and the
    collectives every process must join."""
    return loss if n else loss.nan_to_num()


def load_module(path: str | os.PathLike, map_location="cpu") -> CDRModule:
    """The CDRModule of a checkpoint file or a run folder (`resolve_checkpoint`); any reason
    it cannot be loaded is a one-line DataError naming the file."""
    ckpt = resolve_checkpoint(path)
    read_checkpoint(ckpt)
    try:
        return CDRModule.load_from_checkpoint(ckpt, map_location=map_location)
    except (WeightsError, BackboneMismatch) as err:
        # a checkpoint that stores its frozen backbone by identity rebuilds it here
        raise DataError(ckpt, f"backbone: {err}", "bad_backbone") from None
    except UNREADABLE as err:
        raise DataError(ckpt, f"not a CDR checkpoint ({load_failure(err)})",
                        "bad_checkpoint") from None
