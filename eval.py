"""Test a trained model on a prepared data set.

    python eval.py ckpt=logs/demo/runs/<time> data=synthetic_demo
    python eval.py ckpt=<file.ckpt> data=kitti_object data.root=/data/kitti/object split=all
"""

import hydra
from omegaconf import DictConfig

from cdr.experiment.entry import cli, one_line


@hydra.main(version_base="1.3", config_path="conf", config_name="eval")
def main(cfg: DictConfig) -> None:
    from cdr.experiment.evaluate import evaluate

    with one_line():
        evaluate(cfg)


if __name__ == "__main__":
    cli(main)
