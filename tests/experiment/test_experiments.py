"""The experiment framework end to end: sweeps that end in figures, failing jobs, collect,
resume, reproducibility, every experiment config, TensorBoard."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from conftest import ROOT, compose

from cdr.data.table import read_table
from cdr.experiment.run import run
from cdr.experiment.sweep import collect

TINY_RUN = ["experiment=demo_convnext", "data=synthetic_tiny", "sampling.majority_size=20",
            "trainer.max_epochs=2", "trainer.enable_progress_bar=false", "threads=1"]


def table_row(path, object_id: int) -> dict:
    table = read_table(path)
    i = int((table["object_id"] == object_id).nonzero()[0][0])
    return {k: float(table[k][i]) for k in ("fy", "y1", "y2")}


def train_cli(args: list[str], tmp_path: Path, cache: Path, env=None):
    cmd = [sys.executable, str(ROOT / "train.py"), *args, f"paths.cache_dir={cache}",
           f"paths.log_dir={tmp_path / 'logs'}"]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=600,
                          env={**os.environ, **(env or {})})


def sweep_folder(tmp_path: Path, task: str) -> Path:
    folders = sorted((tmp_path / "logs" / task / "multirun").iterdir())
    assert len(folders) == 1
    return folders[0]


def test_a_sweep_ends_in_figures_and_a_table(tmp_path, test_cache):
    proc = train_cli(["-m", "loss=wkld,mse", *TINY_RUN], tmp_path, test_cache)
    assert proc.returncode == 0, proc.stderr[-3000:]
    # the caches the jobs share were prepared once, before the jobs (PrepareBeforeFanOut)
    assert "before the jobs failed" not in proc.stdout + proc.stderr
    folder = sweep_folder(tmp_path, "demo_convnext")
    for name in ("classwise.png", "distancewise.png", "sweep_results.csv", "sweep_results.md"):
        assert (folder / name).stat().st_size > 0
    assert all((folder / job / "metrics.json").is_file() for job in ("0", "1"))
    summary = collect(folder)  # what the plotting function drew
    metrics = json.loads((folder / "0" / "metrics.json").read_text())["metrics"]
    classes = list(metrics["per_class"])
    bins = [b for b, v in metrics["per_bin"].items() if v["count"]]
    assert list(summary.classwise) == ["loss=wkld", "loss=mse", "Monodepth2", "pinhole prior"]
    for name, values in summary.classwise.items():
        assert list(values) == [c for c in classes if c in metrics["baseline"]["per_class"]
                                or name != "Monodepth2"]
    for name, values in summary.distancewise.items():
        assert set(values) <= set(bins) and (name == "Monodepth2" or list(values) == bins)
    # the prior (training-split heights, fitted per job) is the mean over the jobs
    other = json.loads((folder / "1" / "metrics.json").read_text())["metrics"]
    assert summary.classwise["pinhole prior"]["car"] == pytest.approx(
        (metrics["prior"]["per_class"]["car"]["mae"] + other["prior"]["per_class"]["car"]["mae"])
        / 2)
    # the drawn bars are the runs' numbers (one seed: mean = that run)
    assert summary.classwise["loss=wkld"]["car"] == pytest.approx(
        metrics["per_class"]["car"]["mae"])
    assert summary.classwise["Monodepth2"]["car"] == pytest.approx(
        metrics["baseline"]["per_class"]["car"]["mae"])
    table = (folder / "sweep_results.md").read_text()
    assert "loss=wkld" in table and "Monodepth2" in table and "ddof = 1" in table
    assert "pinhole prior (training heights)" in table and "pinhole prior (KITTI heights)" in table


def test_a_failing_job_does_not_stop_the_figures(tmp_path, test_cache):
    # model.widths=[0] is refused at start: that job fails, the other runs
    proc = train_cli(["-m", "model.widths=[32],[0]", *TINY_RUN], tmp_path, test_cache)
    assert proc.returncode != 0
    assert "job 1 failed: ConfigError: model.widths" in proc.stderr
    folder = sweep_folder(tmp_path, "demo_convnext")
    assert (folder / "0" / "metrics.json").is_file() and (folder / "1" / "failed.json").is_file()
    figures = {p: (folder / p).read_bytes() for p in ("classwise.png", "distancewise.png",
                                                      "sweep_results.csv")}
    assert "1 job(s) did not finish" in (folder / "sweep_results.md").read_text()
    # collect rebuilds the same figures from what finished, and exits non-zero too
    again = subprocess.run([sys.executable, "-m", "cdr.experiment.sweep", "collect", str(folder)],
                           capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert again.returncode == 1
    assert {p: (folder / p).read_bytes() for p in figures} == figures
    summary = collect(folder)
    assert list(summary.classwise) == ["model.widths=[32]", "Monodepth2", "pinhole prior"]
    assert [j.status for j in summary.jobs] == ["finished", "failed"]


def test_kill_and_resume_equals_an_uninterrupted_run(tmp_path, test_cache):
    args = [*TINY_RUN, "trainer.max_epochs=4", "datamodule.batch_size=8", "logger=none"]
    straight = train_cli([*args, f"hydra.run.dir={tmp_path / 'straight'}"], tmp_path,
                         test_cache)
    assert straight.returncode == 0, straight.stderr[-2000:]
    killed_dir = tmp_path / "killed"
    killer = ["+callbacks.killer._target_=kill_callback.KillOnce", "+callbacks.killer.epoch=2",
              "+callbacks.killer.batch=1", f"+callbacks.killer.marker={tmp_path / 'marker'}"]
    env = {"PYTHONPATH": str(ROOT / "tests")}
    killed = train_cli([*args, *killer, f"hydra.run.dir={killed_dir}"], tmp_path, test_cache,
                       env)
    assert killed.returncode != 0 and not (killed_dir / "metrics.json").exists()
    assert (killed_dir / "checkpoints" / "last.ckpt").is_file()
    resumed = train_cli([f"resume={killed_dir}"], tmp_path, test_cache, env)
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    assert "resuming from" in resumed.stdout + resumed.stderr
    a = json.loads((tmp_path / "straight" / "metrics.json").read_text())["metrics"]
    b = json.loads((killed_dir / "metrics.json").read_text())["metrics"]
    assert a == b


def test_same_seed_same_metrics_other_seed_others(tmp_path, test_cache):
    results = []
    for i, seed in enumerate((0, 0, 1)):
        cfg = compose("train", [*TINY_RUN, f"seed={seed}", "logger=none"], tmp_path / str(i),
                      test_cache)
        run(cfg)
        results.append(json.loads((tmp_path / str(i) / "run" / "metrics.json").read_text()))
    assert results[0]["metrics"] == results[1]["metrics"]
    assert results[0]["metrics"]["mae_weighted"] != results[2]["metrics"]["mae_weighted"]
    saved = (tmp_path / "0" / "run" / "run.json").read_text()
    assert "git_commit" in saved and "torch" in saved


SWEPT = {"demo": [{}], "demo_convnext": [{}], "fig3a": [{"sampling": v} for v in ("rnd", "nm1", "nm2")],
         "fig3b": [{"loss": v} for v in ("mse", "wkld")],
         "fig3c": [{"cfactor": v} for v in ("0.3", "0.5")],
         "fig4a": [{"decoder": v} for v in ("base", "dummy")],
         "fig4b": [{"beta": v} for v in ("0", "0.9", "0.99", "0.999")],
         "sim2real": [{}],
         "learning_curve": [{"sampling.train_objects": v} for v in ("40", "null")],
         "geometry_appearance": [{"head": v, "sampling.train_objects": "40"}
                                 for v in ("appearance", "geometry", "both")]}


@pytest.mark.parametrize("experiment", sorted(SWEPT))
def test_every_experiment_composes_and_runs_a_fast_dev_step(experiment, tmp_path, test_cache):
    experiments = sorted(p.stem for p in (ROOT / "conf" / "experiment").glob("*.yaml"))
    assert experiments == sorted(SWEPT)
    for i, values in enumerate(SWEPT[experiment]):
        # the demo keeps its backbone (Lite0, its weights a core dependency; random init here
        # to stay fast): its input size and taps are Lite settings
        backbone = (["backbone.pretrained=false"] if experiment == "demo"
                    else ["backbone=convnext_demo"])
        cfg = compose("train", [
            f"experiment={experiment}", "debug=fdr", "data=synthetic_tiny",
            *backbone, *(f"{k}={v}" for k, v in values.items()),
            "sampling.majority_size=20", "logger=none", "threads=1"],
            tmp_path / str(i), test_cache)
        assert cfg.task_name == experiment
        run(cfg)
        assert (tmp_path / str(i) / "run" / "metrics.json").is_file()


def test_tensorboard_has_curves_scalars_and_figures(tmp_path, test_cache):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    proc = train_cli(["-m", "seed=0", *TINY_RUN], tmp_path, test_cache)
    assert proc.returncode == 0, proc.stderr[-2000:]
    folder = sweep_folder(tmp_path, "demo_convnext")
    events = EventAccumulator(str(folder / "0" / "tensorboard")).Reload()
    tags = set(events.Tags()["scalars"])
    for tag in ("train/loss_epoch", "val/loss", "val/mae_weighted", "test/mae_weighted",
                "test/mae_unweighted", "test/mae/car", "test/baseline/mae_weighted",
                "test/prior/mae_weighted", "test/prior_kitti/mae_weighted"):
        assert tag in tags, tag
    assert len(events.Scalars("val/loss")) == 2  # one per epoch
    assert any(t.startswith("test/mae_bin/") for t in tags)
    figures = EventAccumulator(str(folder / "tensorboard")).Reload()
    assert {"sweep/classwise", "sweep/distancewise"} <= set(figures.Tags()["images"])


def test_eval_tests_a_checkpoint_on_real_frames(tmp_path, test_cache, kitti_object_root):
    # a model trained on synthetic data, tested on the shared KITTI frames (label boxes)
    cfg = compose("train", [*TINY_RUN, "logger=none"], tmp_path / "train", test_cache)
    run(cfg)
    run_folder = tmp_path / "train" / "run"
    cmd = [sys.executable, str(ROOT / "eval.py"), f"ckpt={run_folder}", "data=kitti_object",
           f"data.root={kitti_object_root}", "split=all", "data.num_workers=0",
           f"paths.cache_dir={tmp_path / 'cache'}", f"paths.log_dir={tmp_path / 'logs'}",
           f"hydra.run.dir={tmp_path / 'eval'}"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    result = json.loads((tmp_path / "eval" / "metrics.json").read_text())
    assert result["metrics"]["n"] == 64  # every labelled object of the seven classes
    assert result["run"]["checkpoint"].endswith("best.ckpt")
    assert result["metrics"]["baseline"] == {"n": 0}  # no Monodepth2 files for these frames
    rows = (tmp_path / "eval" / "predictions.csv").read_text().splitlines()
    assert len(rows) == 65
    # comparison.md: the model and both priors per class, as metrics.json has them
    car = next(line for line in (tmp_path / "eval" / "comparison.md").read_text().splitlines()
               if line.startswith("| car |"))
    m = result["metrics"]
    assert car == (f"| car | 46 | {m['per_class']['car']['mae']:.2f} | "
                   f"{m['prior']['per_class']['car']['mae']:.2f} | "
                   f"{m['prior_kitti']['per_class']['car']['mae']:.2f} |")
    # both priors on the same 64 objects; the training heights are the checkpoint's
    metrics = result["metrics"]
    assert metrics["prior"]["n"] == metrics["prior_kitti"]["n"] == 64
    heights = torch.load(run_folder / "checkpoints" / "best.ckpt", map_location="cpu",
                         weights_only=False)["hyper_parameters"]["prior_heights"]
    header = rows[0].split(",")
    for line in rows[1:4]:
        row = dict(zip(header, line.split(",")))
        obj = table_row(result["run"]["data"]["table"], int(row["object_id"]))
        expected = obj["fy"] * heights[int(row["cls"])] / (obj["y2"] - obj["y1"])
        assert float(row["prior"]) == pytest.approx(expected, abs=1e-3)
    # the crops were made with the checkpoint's settings (protocol=authors: its padding and
    # box normalisation), not eval.yaml's
    done = [json.loads(p.read_text()) for p in (tmp_path / "cache").rglob("crops-*/done.json")]
    assert [d["crop"]["padding"] for d in done] == ["authors"]
    assert done[0]["crop"]["box_norm"] == "nominal" and done[0]["crop"]["cfactor"] == 0.3


def test_eval_names_the_ckpt_key_for_a_missing_checkpoint(tmp_path):
    from cdr.errors import ConfigError
    from cdr.experiment.evaluate import checkpoint_path

    (tmp_path / "run").mkdir()
    with pytest.raises(ConfigError, match=r"^ckpt: .*run: run folder has no checkpoints/best"):
        checkpoint_path(tmp_path / "run")
    with pytest.raises(ConfigError, match=r"^ckpt: .*none\.ckpt: checkpoint file is missing"):
        checkpoint_path(tmp_path / "none.ckpt")
    (tmp_path / "run" / "checkpoints").mkdir()
    (tmp_path / "run" / "checkpoints" / "last.ckpt").write_bytes(b"")
    assert checkpoint_path(tmp_path / "run") == tmp_path / "run" / "checkpoints" / "last.ckpt"


def test_caches_only_builds_the_feature_store_and_trains_nothing(tmp_path, test_cache):
    demo = ["experiment=demo", "data=synthetic_tiny", "backbone.pretrained=false",
            "sampling.majority_size=20", "trainer.max_epochs=1", "logger=none", "threads=1",
            "trainer.enable_progress_bar=false", f"paths.log_dir={tmp_path / 'logs'}"]
    cfg = compose("train", [*demo, "caches_only=true"], tmp_path / "warm", test_cache)
    assert run(cfg) != run(cfg)  # NaN: no metric, nothing trained
    assert not (tmp_path / "warm" / "run").exists()
    run(compose("train", demo, tmp_path / "job", test_cache))
    timings = json.loads((tmp_path / "job" / "run" / "metrics.json").read_text())["run"][
        "timings"]
    assert timings["feature_store"]["built"] is False  # the job found the warmed store
