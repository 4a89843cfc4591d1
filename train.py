"""Train and test CDR.

    python train.py                                  # the paper's defaults, protocol=authors
    python train.py experiment=demo                  # synthetic data, frozen Lite0 features, CPU minutes
    python train.py -m loss=wkld,mse seed=0,1,2,3,4  # a sweep; figures land in the sweep folder
    python train.py resume=<run folder>              # continue a killed run
"""

import hydra
from omegaconf import DictConfig

from cdr.experiment.entry import cli, one_line


@hydra.main(version_base="1.3", config_path="conf", config_name="train")
def main(cfg: DictConfig) -> float:
    from cdr.experiment.run import run

    with one_line():
        return run(cfg)


if __name__ == "__main__":
    cli(main)
