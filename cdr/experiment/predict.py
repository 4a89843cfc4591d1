"""`predict.py`'s job: its settings (PredictSpec, from conf/predict.yaml) -> the inference
wing's folder loop."""

from __future__ import annotations

import torch

from cdr.errors import ConfigError
from cdr.experiment.specs import PredictSpec
from cdr.inference.box_sources import BoxSource
from cdr.inference.folder import predict_folder
from cdr.inference.predictor import Predictor, intrinsics


def predict(spec: PredictSpec) -> dict:
    """`predict.py`'s settings -> predict_folder's summary."""
    if spec.threads:
        torch.set_num_threads(spec.threads)
    source = BoxSource(spec.boxes[0], spec.boxes[1], spec.conf_threshold) if spec.boxes else None
    if spec.fx is not None:
        try:
            intrinsics(spec.fx, spec.fy, None)
        except ValueError as err:
            raise ConfigError(str(err)) from None
    predictor = Predictor.load(spec.ckpt, spec.device)
    return predict_folder(predictor, spec.images, source, spec.out, spec.fx, spec.fy,
                          spec.calib, spec.draw)


def prediction_failure(summary: dict, strict: bool = False) -> str | None:
    """Why predict.py exits with code 1 although it ran, or None: no frame was written, or
    (`strict=true`, for pipelines) a frame or box had a problem."""
    problems = summary["problems"]
    if not summary["written"]:
        return (f"images: no frame written ({summary['images']} images, {len(problems)} "
                f"problems: {summary['out']}/summary.json)")
    if strict and problems:
        return (f"strict: {len(problems)} problems ({summary['out']}/summary.json), the first: "
                f"{problems[0]}")
    return None
