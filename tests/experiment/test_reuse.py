"""reuse_finished: a job with a finished job's config and code takes its results; any other
job trains (cdr/experiment/reuse.py)."""

from __future__ import annotations

import json
import subprocess

from conftest import compose
from omegaconf import open_dict
from test_experiments import TINY_RUN

from cdr.experiment.reuse import code_identity, job_key
from cdr.experiment.run import run


def test_the_paper_s_fixed_setting_has_one_key_in_every_sweep(tmp_path):
    def key(experiment, axis, seed=0, code="commit"):
        cfg = compose("train", [f"experiment={experiment}", "reproduce=synthetic", axis,
                                f"seed={seed}"], tmp_path / experiment, tmp_path / "cache")
        return job_key(cfg, code)

    fixed = key("fig3b", "loss=wkld")
    # the same job in Figures 3c, 4a and 4b (its own task name, run folder and logs)
    assert key("fig3c", "cfactor=0.3") == key("fig4a", "decoder=base") == fixed
    assert key("fig4b", "beta=0.99") == fixed
    assert key("fig3a", "sampling=rnd") == key("fig3b", "loss=mse") != fixed
    # other settings, seeds or code are other jobs
    assert len({fixed, key("fig3c", "cfactor=0.5"), key("fig4b", "beta=0.9"),
                key("fig3b", "loss=wkld", seed=1), key("fig3b", "loss=wkld", code="other")}) == 5


def test_code_identity_follows_uncommitted_changes(tmp_path):
    repo = tmp_path / "repo"
    repo.mkdir()

    def git(*args):
        subprocess.run(["git", *args], cwd=repo, check=True, capture_output=True)

    (tmp_path / "plain").mkdir()
    assert code_identity(tmp_path / "plain") is None  # no git checkout: no key
    git("init", "-q")
    (repo / "model.py").write_text("x = 1\n")
    git("add", "model.py")
    git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "c")
    clean = code_identity(repo)
    assert len(clean) == 40
    (repo / "model.py").write_text("x = 2\n")
    edited = code_identity(repo)
    assert edited.startswith(clean + "+dirty:")
    (repo / "model.py").write_text("x = 3\n")
    assert len({clean, edited, code_identity(repo)}) == 3


def test_a_finished_job_is_reused_and_any_other_trains(tmp_path, test_cache):
    def job(name, seed, task):
        cfg = compose("train", [*TINY_RUN, f"seed={seed}", f"task_name={task}", "logger=none",
                                "reuse_finished=true"], tmp_path / name, test_cache)
        with open_dict(cfg):
            cfg.paths.log_dir = str(tmp_path / "logs")  # one log folder, as in a sweep root
        metric = run(cfg)
        out = tmp_path / name / "run"
        return metric, json.loads((out / "metrics.json").read_text()), out

    metric, first, first_dir = job("first", 0, "fig3b")
    assert "reused_from" not in first["run"]
    again, reused, reused_dir = job("again", 0, "fig3c")
    assert reused["run"]["reused_from"] == str(first_dir.resolve())
    assert reused["metrics"] == first["metrics"] and again == metric
    assert ((reused_dir / "predictions.csv").read_text()
            == (first_dir / "predictions.csv").read_text())
    assert not (reused_dir / "checkpoints").exists()  # nothing trained
    _, other, _ = job("other", 1, "fig3c")
    assert "reused_from" not in other["run"]
    assert other["metrics"]["mae_weighted"] != first["metrics"]["mae_weighted"]


def test_a_job_run_again_into_its_own_folder_keeps_its_results_and_trains_nothing(
        tmp_path, test_cache):
    cfg = compose("train", [*TINY_RUN, "seed=0", "logger=none", "reuse_finished=true"],
                  tmp_path, test_cache)
    with open_dict(cfg):
        cfg.paths.log_dir = str(tmp_path / "logs")
    metric = run(cfg)
    out = tmp_path / "run"
    before = {name: (out / name).read_bytes() for name in ("metrics.json", "predictions.csv",
                                                          "run.json")}
    checkpoints = sorted(p.name for p in (out / "checkpoints").iterdir())
    # a make target run again: the same config, the same sweep folder
    assert run(cfg) == metric
    assert {name: (out / name).read_bytes() for name in before} == before
    assert sorted(p.name for p in (out / "checkpoints").iterdir()) == checkpoints
    assert "reused_from" not in json.loads(before["metrics.json"])["run"]
