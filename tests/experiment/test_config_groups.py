"""Every option of every config group composes with train.yaml and passes the run's checks
(RunSpec), so no preset can rot unnoticed; and --help lists the paper's five axes."""

from __future__ import annotations

import importlib.util
import subprocess
import sys

import pytest
from conftest import ROOT, compose

from cdr.experiment.specs import RunSpec

CONF = ROOT / "conf"
#: groups Hydra itself owns (hydra/, composed by the entry points) or that are the user's
#: (local/, empty in the checkout)
SKIP_GROUPS = {"hydra", "local"}
#: what some options need besides themselves to form a runnable job
NEEDS = {("data", "kitti_object"): ["data.root=/data/kitti/object"],
         ("data", "kitti_raw"): ["data.root=/data/kitti_raw", "data.detections=beside"]}
#: options that need an optional extra: its import name
EXTRAS = {("hparams_search", "cdr_optuna"): "hydra_plugins.hydra_optuna_sweeper"}


def _options() -> list[tuple[str, str]]:
    return [(group.name, option.stem) for group in sorted(CONF.iterdir())
            if group.is_dir() and group.name not in SKIP_GROUPS
            for option in sorted(group.glob("*.yaml"))]


def test_the_groups_are_found():
    groups = {g for g, _ in _options()}
    assert {"data", "protocol", "sampling", "loss", "decoder", "backbone", "experiment",
            "trainer", "logger", "debug"} <= groups


@pytest.mark.parametrize("group, option", _options())
def test_every_option_of_every_group_composes(group, option, tmp_path, test_cache):
    extra = EXTRAS.get((group, option))
    if extra and importlib.util.find_spec(extra.split(".")[0]) is None:
        pytest.skip(f"needs the {extra} plugin (pip install -e .[sweep])")
    cfg = compose("train", [f"{group}={option}", *NEEDS.get((group, option), [])], tmp_path,
                  test_cache)
    spec = RunSpec.from_config(cfg)
    if group in ("sampling", "protocol", "loss", "decoder", "backbone", "data"):
        # the option is the one in force (its name is what the group selects)
        chosen = {"sampling": spec.sampling.strategy, "protocol": spec.protocol.name,
                  "loss": spec.module.loss, "decoder": spec.module.decoder,
                  "backbone": spec.module.backbone["name"],
                  "data": spec.prepare.data.name}[group]
        assert chosen == option


def test_help_lists_the_five_ablation_axes():
    done = subprocess.run([sys.executable, "train.py", "--help"], cwd=ROOT, capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    axes = [line for line in done.stdout.splitlines() if line.startswith("(")]
    assert [a.split()[1].split("=")[0] for a in axes] == ["sampling", "loss", "cfactor",
                                                            "decoder", "beta"]
