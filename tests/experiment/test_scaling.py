"""Scaling out: the Optuna search (and continuing it), the joblib and SLURM launchers, DDP.
Tests of the plugins skip without the sweep extra (pip install -e .[sweep])."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
import yaml
from conftest import ROOT
from test_experiments import TINY_RUN, train_cli

from cdr.errors import ConfigError

SWEEP_EXTRA = "needs the sweep extra: pip install -e .[sweep]"


def need(module: str):
    return pytest.importorskip(module, reason=SWEEP_EXTRA)


def compose_with_hydra(overrides: list[str], tmp_path: Path):
    """The train config with its hydra node, as a multirun composes it."""
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir
    from hydra.core.hydra_config import HydraConfig

    from cdr.experiment.resolvers import register_resolvers

    register_resolvers()

    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        cfg = hydra_compose("train", overrides=[
            f"paths.log_dir={tmp_path / 'logs'}", f"hydra.sweep.dir={tmp_path / 'sweep'}",
            "hydra.job.name=cdr", *overrides], return_hydra_config=True)
    HydraConfig().set_config(cfg)
    return cfg


# ---- Optuna ---------------------------------------------------------------------------------

def test_the_search_space_is_what_the_paper_tuned(tmp_path):
    need("hydra_plugins.hydra_optuna_sweeper")
    cfg = compose_with_hydra(["hparams_search=cdr_optuna"], tmp_path)
    sweeper = cfg.hydra.sweeper
    assert sweeper._target_.endswith("OptunaSweeper") and sweeper.direction == "minimize"
    assert sweeper.sampler._target_ == "optuna.samplers.TPESampler"
    assert sweeper.sampler.seed == 0
    assert sweeper.storage == f"sqlite:///{tmp_path / 'logs'}/optuna.db"
    assert sweeper.study_name == cfg.task_name
    # a validation metric, never a test metric
    assert cfg.optimized_metric.startswith("val/")
    assert set(sweeper.params) == {"model.fc_layers", "model.fc_width", "model.lr",
                                   "datamodule.batch_size", "sampling.majority_size"}
    assert sweeper.params["model.lr"].startswith("tag(log")
    # without overrides the regression block is the paper's
    assert list(cfg.model.widths) == [512, 256, 128, 64, 32]


@pytest.mark.slow
def test_an_optuna_search_writes_its_best_parameters_and_continues(tmp_path):
    need("hydra_plugins.hydra_optuna_sweeper")
    need("hydra_plugins.hydra_joblib_launcher")
    import optuna

    # a fresh cache: the data is generated and prepared once, before the jobs fan out
    cache = tmp_path / "cache"
    tiny = [a for a in TINY_RUN if not a.startswith("sampling.majority_size=")]
    search = ["hparams_search=cdr_optuna", *tiny, "logger=none",
              "sampling.majority_size=int(interval(10,25))", "hydra.sweeper.n_jobs=2",
              "hydra/launcher=joblib", "hydra.launcher.n_jobs=2"]
    first = train_cli([*search, "hydra.sweeper.n_trials=4"], tmp_path, cache)
    assert first.returncode == 0, first.stderr[-3000:]
    # continued with another sampler seed: the first run's random start-up draws are not
    # proposed again
    again = train_cli([*search, "hydra.sweeper.n_trials=2", "hydra.sweeper.sampler.seed=1"],
                      tmp_path, cache)
    assert again.returncode == 0, again.stderr[-3000:]

    study = optuna.load_study(study_name="demo_convnext",
                              storage=f"sqlite:///{tmp_path / 'logs'}/optuna.db")
    trials = study.trials
    assert len(trials) == 6 and all(t.state.name == "COMPLETE" for t in trials)
    assert len({tuple(sorted(t.params.items())) for t in trials}) == 6
    sweeps = sorted((tmp_path / "logs" / "demo_convnext" / "multirun").iterdir())
    assert len(sweeps) == 2
    jobs = [json.loads((job / "metrics.json").read_text())
            for sweep in sweeps for job in sorted(sweep.iterdir()) if job.name.isdigit()]
    # each trial's value is the validation metric its job recorded, not a test metric
    recorded = sorted(job["run"]["optimized_metric"]["val/mae_weighted"] for job in jobs)
    assert sorted(t.value for t in trials) == pytest.approx(recorded)
    best = yaml.safe_load((sweeps[1] / "optimization_results.yaml").read_text())
    assert best["best_value"] == pytest.approx(min(recorded))
    assert best["best_params"] == study.best_params
    assert set(best["best_params"]) == {"model.fc_layers", "model.fc_width", "model.lr",
                                        "datamodule.batch_size", "sampling.majority_size"}
    for job in (j for sweep in sweeps for j in sweep.iterdir() if j.name.isdigit()):
        assert "reusing object table" in (job / "train.log").read_text()


def test_a_sweep_over_the_data_prepares_nothing_before_its_jobs(tmp_path):
    from omegaconf import OmegaConf

    from cdr.experiment.callbacks import PrepareBeforeFanOut

    cfg = compose_with_hydra([f"paths.cache_dir={tmp_path / 'cache'}", "data=synthetic_tiny"],
                             tmp_path)
    OmegaConf.set_readonly(cfg.hydra, False)
    cfg.hydra.overrides.task = ["data=synthetic_tiny,synthetic_demo", "seed=0"]
    PrepareBeforeFanOut().on_multirun_start(cfg)
    # the log folder (where the Optuna study lives) exists; no data was generated
    assert (tmp_path / "logs").is_dir() and not (tmp_path / "cache").exists()


# ---- SLURM ----------------------------------------------------------------------------------

def test_the_slurm_launcher_submits_one_task_per_device(tmp_path, monkeypatch):
    need("hydra_plugins.hydra_submitit_launcher")
    import submitit
    from hydra.utils import instantiate

    cfg = compose_with_hydra(["hydra/launcher=slurm", "trainer=ddp", "trainer.devices=4",
                              "trainer.num_nodes=2", "hydra.launcher.partition=gpu"], tmp_path)
    launcher = instantiate(cfg.hydra.launcher)
    launcher.setup(hydra_context=None, task_function=None, config=cfg)

    class Submitted(Exception):
        pass

    def submit(executor, fn, *args):  # instead of sbatch: the script it would be given
        raise Submitted(executor._executor._make_submission_file_text("python train.py", "0"))

    # no cluster here: submitit looks for srun, and sbatch is never called
    monkeypatch.setattr(submitit.SlurmExecutor, "affinity", classmethod(lambda cls: 2))
    monkeypatch.setattr(submitit.AutoExecutor, "map_array", submit)
    with pytest.raises(Submitted) as submitted:
        launcher.launch([["seed=0"], ["seed=1"]], initial_job_idx=0)
    sbatch = {line.split()[1] for line in str(submitted.value).splitlines()
              if line.startswith("#SBATCH")}
    assert {"--nodes=2", "--ntasks-per-node=4", "--gpus-per-node=4", "--cpus-per-task=8",
            "--mem=64GB", "--partition=gpu", "--time=720"} <= sbatch


# ---- DDP ------------------------------------------------------------------------------------

@pytest.mark.slow  # two processes of a whole training job: ≈ 23 s; the default suite stays under 5 min
def test_two_ddp_processes_test_as_one_process_does(tmp_path, test_cache):
    # global batch 13 of 27 training samples (12 cars kept): shares of 7 and 6, and a last
    # batch of 1 that leaves the second process an empty share; validation (7) and test (19)
    # split unevenly. Augmentation is on: each process draws for the whole batch and keeps its
    # share.
    tiny = [a for a in TINY_RUN if not a.startswith("sampling.majority_size=")]
    args = [*tiny, "sampling.majority_size=12", "logger=none", "datamodule.batch_size=13",
            "trainer.accelerator=cpu"]
    one = train_cli([*args, f"hydra.run.dir={tmp_path / 'one'}"], tmp_path, test_cache)
    assert one.returncode == 0, one.stderr[-3000:]
    two = train_cli([*args, "trainer=ddp", "trainer.devices=2",
                     f"hydra.run.dir={tmp_path / 'two'}"], tmp_path, test_cache)
    assert two.returncode == 0, two.stderr[-3000:]
    split = json.loads((tmp_path / "two" / "split.json").read_text())
    assert len(split["train"]) % 13 == 1 and len(split["valid"]) % 2 == 1
    a, b = (json.loads((tmp_path / run / "metrics.json").read_text()) for run in ("one", "two"))
    assert b["metrics"]["n"] == a["metrics"]["n"] == len(split["test"])
    assert b["run"]["optimized_metric"]["val/mae_weighted"] == pytest.approx(
        a["run"]["optimized_metric"]["val/mae_weighted"], rel=1e-5)
    for key in ("mae_weighted", "mae_unweighted", "rmse", "abs_rel"):
        assert b["metrics"][key] == pytest.approx(a["metrics"][key], rel=1e-5), key
    for name, values in a["metrics"]["per_class"].items():
        assert b["metrics"]["per_class"][name]["count"] == values["count"]
        assert b["metrics"]["per_class"][name]["mae"] == pytest.approx(values["mae"], rel=1e-5)
    rows = [(tmp_path / run / "predictions.csv").read_text().splitlines() for run in ("one", "two")]
    assert [r.split(",")[0] for r in rows[0]] == [r.split(",")[0] for r in rows[1]]
    # the second process ran, read the caches the first had built and wrote no results
    second = (tmp_path / "two" / "train_ddp_process_1.log").read_text()
    assert "GLOBAL_RANK: 1, MEMBER: 2/2" in second and "reusing object table" in second
    assert "test: weighted MAE" not in second


def test_ddp_launches_that_would_not_run_this_job_are_refused():
    import lightning as L

    from cdr.experiment.distributed import check_launch

    def trainer(strategy):
        return L.Trainer(accelerator="cpu", devices=2, strategy=strategy, logger=False,
                         enable_progress_bar=False)

    check_launch(trainer("ddp"), in_multirun=False)
    with pytest.raises(ConfigError, match="multirun"):
        check_launch(trainer("ddp"), in_multirun=True)
    with pytest.raises(ConfigError, match="spawned"):
        check_launch(trainer("ddp_spawn"), in_multirun=False)


def test_augmenting_a_share_draws_what_one_process_draws():
    from cdr.method.augment import augment_batch, augment_generator

    crops = torch.randint(0, 256, (7, 3, 16, 16), dtype=torch.uint8)
    eligible = torch.tensor([1, 1, 0, 1, 1, 1, 0], dtype=torch.bool)
    whole = augment_batch(crops, eligible, augment_generator(3, 1, 2))
    for rank in range(2):
        share = slice(rank, None, 2)
        part = augment_batch(crops[share], eligible[share], augment_generator(3, 1, 2),
                             drawn_for=7, share=share)
        assert torch.allclose(part, whole[share], atol=1e-6)
