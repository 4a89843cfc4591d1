"""Distances for new images with a trained checkpoint.

    python predict.py ckpt=logs/train/runs/<time> images=<folder> detections=<YOLO txt folder> \
        calib=<KITTI calib file or folder>
    python predict.py ckpt=best.ckpt images=frame.png boxes=boxes.json fx=1000 fy=1000
"""

import sys

import hydra
from omegaconf import DictConfig

from cdr.experiment.checks import check_job_overrides
from cdr.experiment.entry import cli, one_line


@hydra.main(version_base="1.3", config_path="conf", config_name="predict")
def main(cfg: DictConfig) -> None:
    from cdr.experiment.predict import predict, prediction_failure
    from cdr.experiment.specs import PredictSpec

    with one_line():
        check_job_overrides(cfg)
        spec = PredictSpec.from_config(cfg)
        summary = predict(spec)
    print(f"{summary['written']} of {summary['images']} frames, {summary['objects']} objects, "
          f"{len(summary['problems'])} problems: {summary['out']}")
    failure = prediction_failure(summary, spec.strict)
    if failure:
        print(f"error: {failure}", file=sys.stderr)
        sys.exit(1)


if __name__ == "__main__":
    sys.exit(cli(main))
