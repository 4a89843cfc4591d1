"""Errors a user can cause, through the entry points: one line `error: <what>: <problem>`,
printed once, exit code 2, no traceback (issue 15, defects 4 and 6); and what the run folder
keeps when it is resumed (defect 9)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch
import yaml
from conftest import ROOT

TINY = ["experiment=demo_convnext", "data=synthetic_tiny", "sampling.majority_size=20",
        "trainer.enable_progress_bar=false", "logger=none", "threads=1"]


def entry_point(script: str, args: list[str], tmp_path: Path, cache: Path, env=None):
    cmd = [sys.executable, str(ROOT / script), *args, f"paths.cache_dir={cache}",
           f"paths.log_dir={tmp_path / 'logs'}"]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=600,
                          env={**os.environ, **(env or {})})


def assert_one_line(proc, start: str) -> str:
    """Exit code 2 and the error once, as one `error: ` line on stderr, with no traceback."""
    output = proc.stdout + proc.stderr
    assert proc.returncode == 2, output[-3000:]
    lines = [line for line in proc.stderr.splitlines() if line.startswith("error: ")]
    assert len(lines) == 1, output[-3000:]
    assert lines[0].startswith(f"error: {start}"), lines[0]
    assert output.count(lines[0][len("error: "):]) == 1  # not logged besides
    assert "Traceback" not in output and "Error executing job" not in output
    return lines[0]


def saved_checkpoint(path: Path) -> Path:
    torch.save({"state_dict": {"w": torch.zeros(64, 64)}, "epoch": 0}, path)
    return path


def test_a_pool_smaller_than_majority_size(tmp_path, test_cache):
    proc = entry_point("train.py", ["experiment=demo", "data=synthetic_tiny", "threads=1"],
                       tmp_path, test_cache)
    assert_one_line(proc, "sampling.majority_size: 1500 is larger than the pool (")


def test_pretrained_weights_not_obtainable_offline(tmp_path, test_cache):
    offline = {"TORCH_HOME": str(tmp_path / "torch"), "https_proxy": "http://127.0.0.1:9",
               "HTTPS_PROXY": "http://127.0.0.1:9", "no_proxy": "", "NO_PROXY": ""}
    proc = entry_point("train.py", [*TINY, "backbone=convnext_tiny", "backbone.pretrained=true"],
                       tmp_path, test_cache, offline)
    line = assert_one_line(proc, "convnext_tiny: pretrained weights convnext_tiny-983f1562.pth "
                                 f"are not in {tmp_path / 'torch' / 'hub' / 'checkpoints'}")
    assert line.endswith("put the file there, or set backbone.weights=<file>")


@pytest.mark.parametrize("content, problem", [
    (None, "no such weights file"),
    (b"garbage, not a checkpoint\n", "not a readable torch checkpoint (UnpicklingError: "),
])
def test_a_missing_or_garbage_backbone_weights_file(content, problem, tmp_path, test_cache):
    weights = tmp_path / "weights.pth"
    if content is not None:
        weights.write_bytes(content)
    proc = entry_point("train.py", [*TINY, f"backbone.weights={weights}"], tmp_path,
                       test_cache)
    assert_one_line(proc, f"{weights}: {problem}")
    # torch's advice to load with weights_only=False (running the file's code) is not passed on
    assert "weights_only" not in proc.stderr


@pytest.mark.parametrize("damage, problem", [
    ("garbage", "not a CDR checkpoint (UnpicklingError: "),
    ("truncated", "a truncated or damaged checkpoint ("),
])
def test_a_truncated_or_garbage_checkpoint_given_to_eval(damage, problem, tmp_path):
    ckpt = saved_checkpoint(tmp_path / "model.ckpt")
    if damage == "garbage":
        ckpt.write_bytes(b"\x80\x02garbage" * 100)
    else:
        ckpt.write_bytes(ckpt.read_bytes()[:ckpt.stat().st_size // 2])
    proc = entry_point("eval.py", [f"ckpt={ckpt}", "data=synthetic_tiny"], tmp_path,
                       tmp_path / "cache")
    assert_one_line(proc, f"ckpt: {ckpt}: {problem}")
    assert "weights_only" not in proc.stderr


def test_zero_epochs_is_refused_before_any_work(tmp_path, test_cache):
    # an untrained model's test would write a normal-looking metrics.json (defect 6)
    run_dir = tmp_path / "run"
    proc = entry_point("train.py", [*TINY, "trainer.max_epochs=0", f"hydra.run.dir={run_dir}"],
                       tmp_path, test_cache)
    assert_one_line(proc, "trainer.max_epochs: 0 trains nothing")
    assert not (run_dir / "metrics.json").exists()


# --- resume ----------------------------------------------------------------------------------

KILLED = [*TINY, "trainer.max_epochs=2", "datamodule.batch_size=8",
          "+callbacks.killer._target_=kill_callback.KillOnce", "+callbacks.killer.epoch=1",
          "+callbacks.killer.batch=1"]


@pytest.fixture(scope="module")
def killed_run(tmp_path_factory, test_cache) -> Path:
    """A run folder whose job was killed in its second epoch (last.ckpt of the first)."""
    tmp = tmp_path_factory.mktemp("killed")
    folder = tmp / "run"
    proc = entry_point("train.py", [*KILLED, f"+callbacks.killer.marker={tmp / 'marker'}",
                                    f"hydra.run.dir={folder}"], tmp, test_cache,
                       {"PYTHONPATH": str(ROOT / "tests")})
    assert proc.returncode != 0 and (folder / "checkpoints" / "last.ckpt").is_file()
    assert not (folder / "metrics.json").exists()
    return folder


def copy_of(run: Path, tmp_path: Path) -> Path:
    folder = tmp_path / "run"
    shutil.copytree(run, folder)
    # the saved config names its own folder: the copy's is its own
    config = folder / ".hydra" / "config.yaml"
    config.write_text(config.read_text().replace(str(run), str(folder)))
    return folder


def test_a_truncated_last_ckpt_on_resume(killed_run, tmp_path, test_cache):
    folder = copy_of(killed_run, tmp_path)
    last = folder / "checkpoints" / "last.ckpt"
    last.write_bytes(last.read_bytes()[:last.stat().st_size // 3])
    proc = entry_point("train.py", [f"resume={folder}"], tmp_path, test_cache,
                       {"PYTHONPATH": str(ROOT / "tests")})
    line = assert_one_line(proc, f"{last}: a truncated or damaged checkpoint (")
    assert line.endswith("move it away to train this run again from its start")


def test_resume_keeps_the_overrides_and_writes_into_the_run_folder(killed_run, tmp_path,
                                                                   test_cache):
    folder = copy_of(killed_run, tmp_path)
    started = yaml.safe_load((folder / ".hydra" / "overrides.yaml").read_text())
    saved = {p.name: p.read_bytes() for p in (folder / ".hydra").iterdir()}
    before = json.loads((folder / "run.json").read_text())
    proc = entry_point("train.py", [f"resume={folder}"], tmp_path, test_cache,
                       {"PYTHONPATH": str(ROOT / "tests")})
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "resuming from" in proc.stdout + proc.stderr
    assert TINY[0] in started and not any(o.startswith("resume=") for o in started)
    metrics = json.loads((folder / "metrics.json").read_text())["run"]
    assert metrics["overrides"] == started and metrics["resumed"] is True
    run = json.loads((folder / "run.json").read_text())
    assert run["overrides"] == started and run["git_commit"] == before["git_commit"]
    assert len(run["resumes"]) == 1 and "packages" in run["resumes"][0]
    # the run folder's own .hydra/ is kept, and no other run folder was made
    assert {p.name: p.read_bytes() for p in (folder / ".hydra").iterdir()} == saved
    assert not (tmp_path / "logs").exists()
    assert "resuming from" in (folder / "train.log").read_text()
