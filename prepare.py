"""Prepare a data set: object table (LIDAR ground truth, boxes, baseline) and crop cache.

    python prepare.py data=kitti_object data.root=/data/kitti/object data.boxes=labels
    python prepare.py data=synthetic_tiny
"""

import sys

import hydra
from omegaconf import DictConfig

from cdr.experiment.checks import check_job_overrides
from cdr.experiment.entry import cli, one_line


@hydra.main(version_base="1.3", config_path="conf", config_name="prepare")
def main(cfg: DictConfig) -> None:
    from cdr.experiment.run import prepare_data
    from cdr.experiment.specs import DataSettings

    with one_line():
        check_job_overrides(cfg)
        prepared = prepare_data(DataSettings.from_config(cfg))
    print(f"object table: {prepared.table_path}\ncrops: {prepared.crops_dir}")


if __name__ == "__main__":
    sys.exit(cli(main))
