"""Errors a user can cause, through the entry points: one line `error: <what>: <problem>`,
printed once, exit code 2, no traceback; and what the run folder keeps when it is resumed."""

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
    # the run folder's own .hydra/ is kept, and no other run folder was made (paths.log_dir,
    # applied on resume, holds the finished-job index only)
    assert {p.name: p.read_bytes() for p in (folder / ".hydra").iterdir()} == saved
    assert [p.name for p in (tmp_path / "logs").iterdir()] == ["finished_jobs"]
    assert "resuming from" in (folder / "train.log").read_text()


def test_resume_applies_what_changes_how_it_goes_on_and_refuses_the_rest(killed_run, tmp_path,
                                                                          test_cache):
    folder = copy_of(killed_run, tmp_path)
    proc = entry_point("train.py", [f"resume={folder}", "trainer.max_epochs=5", "seed=9",
                                    "loss=mse"], tmp_path, test_cache,
                       {"PYTHONPATH": str(ROOT / "tests")})
    line = assert_one_line(proc, "resume: a resumed run keeps its own config, so these "
                                 "overrides would be ignored: seed=9 loss=mse (")
    assert "trainer.max_epochs" in line and not (folder / "metrics.json").exists()
    proc = entry_point("train.py", [f"resume={folder}", "trainer.max_epochs=3"], tmp_path,
                       test_cache, {"PYTHONPATH": str(ROOT / "tests")})
    assert proc.returncode == 0, proc.stderr[-3000:]
    last = torch.load(folder / "checkpoints" / "last.ckpt", weights_only=False)
    assert last["epoch"] == 2  # epochs 0, 1, 2: the third was trained on resume
    run = json.loads((folder / "run.json").read_text())
    assert run["resumes"][0]["overrides"] == ["trainer.max_epochs=3",
                                              f"paths.cache_dir={test_cache}",
                                              f"paths.log_dir={tmp_path / 'logs'}"]


def test_a_run_trained_again_from_its_start_is_the_one_eval_tests(killed_run, tmp_path,
                                                                   test_cache):
    """last.ckpt moved away, as the truncated-checkpoint message advises: the run trains
    from its start, its new best replaces best.ckpt (no best-v1.ckpt beside the old one),
    and eval.py ckpt=<run> tests the checkpoint metrics.json was computed from."""
    folder = copy_of(killed_run, tmp_path)
    (folder / "checkpoints" / "last.ckpt").rename(tmp_path / "last.ckpt")
    proc = entry_point("train.py", [f"resume={folder}"], tmp_path, test_cache,
                       {"PYTHONPATH": str(ROOT / "tests")})
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert sorted(p.name for p in (folder / "checkpoints").iterdir()) == ["best.ckpt",
                                                                          "last.ckpt"]
    run = json.loads((folder / "metrics.json").read_text())
    best = folder / "checkpoints" / "best.ckpt"
    assert run["run"]["checkpoint"] == str(best)
    assert json.loads((folder / "run.json").read_text())["tested"] == {
        key: run["run"][key] for key in ("checkpoint", "checkpoint_sha256")}
    out = tmp_path / "eval"
    proc = entry_point("eval.py", [f"ckpt={folder}", "data=synthetic_tiny",
                                   f"hydra.run.dir={out}"], tmp_path, test_cache)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert (f"checkpoint {best} (the one its metrics.json was computed from)"
            in proc.stdout + proc.stderr)
    tested = json.loads((out / "metrics.json").read_text())
    assert tested["run"]["checkpoint"] == str(best)
    # the same checkpoint on the same objects (float32 sums in other batches: 1e-7)
    assert tested["metrics"]["mae_weighted"] == pytest.approx(run["metrics"]["mae_weighted"],
                                                              rel=1e-6)


# --- the command line: Hydra's errors, keys no code reads, words for numbers ---------------

@pytest.mark.parametrize("override, start", [
    ("foo=bar", "Could not override 'foo'; Key 'foo' is not a setting (--help lists them)"),
    ("loss=wkdl", "In 'train': Could not find 'loss/wkdl'; Available options in 'loss': "
                  "mse, wkld"),
    ("experiment=dem0", "In 'train': Could not find 'experiment/dem0'; Available options in "
                        "'experiment': demo,"),
    ("+model.lrr=1e-3", "+model.lrr: no part of cdr reads this key, so it would be ignored "
                        "(did you mean model.lr?)"),
    ("seed=abc", "seed: must be an integer, got 'abc'"),
])
def test_the_command_line_gets_one_line(override, start, tmp_path, test_cache):
    proc = entry_point("train.py", [*TINY, override], tmp_path, test_cache)
    assert_one_line(proc, start)
    assert not (tmp_path / "logs").exists() or not list((tmp_path / "logs").rglob("*.ckpt"))


@pytest.mark.parametrize("asked", [True, False])
def test_hydra_s_traceback_only_where_the_user_asked_for_it(asked, tmp_path):
    """HYDRA_FULL_ERROR=1 of the user's keeps Hydra's traceback; the same variable inherited
    from a run (cli sets it, and a DDP rank runs the script again) does not."""
    from cdr.experiment.entry import USER_FULL_ERROR

    env = {k: v for k, v in os.environ.items() if k != USER_FULL_ERROR}
    env["HYDRA_FULL_ERROR"] = "1"
    if not asked:
        env[USER_FULL_ERROR] = ""  # what cli leaves for the processes a run starts
    proc = subprocess.run([sys.executable, str(ROOT / "train.py"), "foo=bar",
                           f"paths.log_dir={tmp_path / 'logs'}"], capture_output=True,
                          text=True, timeout=120, env=env)
    if asked:
        assert proc.returncode != 0 and "Traceback" in proc.stderr, proc.stderr[-2000:]
    else:
        assert_one_line(proc, "Could not override 'foo'")


@pytest.mark.parametrize("args, start", [
    (["ckpt=x", "+batchsize=8"], "+batchsize: no part of cdr reads this key, so it would be "
                                 "ignored (did you mean batch_size?)"),
    ([], "Missing mandatory value: ckpt"),
])
def test_eval_gets_one_line(args, start, tmp_path, test_cache):
    proc = entry_point("eval.py", args, tmp_path, test_cache)
    assert_one_line(proc, start)


@pytest.mark.parametrize("override, line", [
    ("model.lr=abc", "model.lr: must be a number, got 'abc'"),
    ("beta=abc", "beta: must be a number, got 'abc'"),
    ("seed=1.5", "seed: must be an integer, got 1.5"),
    ("datamodule.batch_size=big", "datamodule.batch_size: must be an integer, got 'big'"),
    ("sampling.majority_size=all", "sampling.majority_size: must be an integer, got 'all'"),
    ("trainer.max_epochs=abc", "trainer.max_epochs: must be a number or null, got 'abc'"),
    ("callbacks.early_stopping.patience=x",
     "callbacks.early_stopping.patience: must be a number, got 'x'"),
    ("+trainer.max_epoch=3", "trainer.max_epoch: lightning.pytorch.Trainer takes no such "
                             "argument (did you mean max_epochs?)"),
    ("threads=two", "threads: must be an integer or null, got 'two'"),
])
def test_every_setting_is_checked_before_any_work(override, line, tmp_path):
    from conftest import compose

    from cdr.errors import ConfigError
    from cdr.experiment.checks import check_added_keys
    from cdr.experiment.specs import RunSpec

    cfg = compose("train", [*TINY, override], tmp_path, tmp_path / "cache")
    with pytest.raises(ConfigError) as err:
        check_added_keys(cfg, [override])
        RunSpec.from_config(cfg)
    assert str(err.value) == line


def test_a_trainer_argument_added_with_plus_is_taken(tmp_path):
    from conftest import compose

    from cdr.experiment.checks import check_added_keys
    from cdr.experiment.specs import RunSpec

    override = "+trainer.gradient_clip_val=1.0"
    cfg = compose("train", [*TINY, override], tmp_path, tmp_path / "cache")
    check_added_keys(cfg, [override])
    RunSpec.from_config(cfg)
    assert cfg.trainer.gradient_clip_val == 1.0


# --- the machine's faults ------------------------------------------------------------------

def test_a_name_too_long_for_the_file_system(tmp_path, test_cache):
    proc = entry_point("prepare.py", ["data=synthetic_tiny"], tmp_path,
                       tmp_path / ("c" * 300))
    assert_one_line(proc, f"{tmp_path / ('c' * 300)}")
    assert "a file or folder name is too long for the file system" in proc.stderr


CTRL_C = """
import os, signal, sys
# Ctrl-C as a terminal delivers it: a process started in the background by a shell (CI, `&`)
# inherits SIGINT ignored, and Python then never raises KeyboardInterrupt
signal.signal(signal.SIGINT, signal.default_int_handler)
import cdr.data.prepare as prep
from cdr.data.crops import CropSpec
from cdr.errors import one_line_errors
prep.CHUNK_FRAMES = 2
real = prep._report
seen = []

def report(result, strict):
    seen.append(result.frame_key)
    if len(seen) == 3:  # the user presses Ctrl-C: the whole process group gets it
        os.killpg(os.getpgid(0), signal.SIGINT)
    return real(result, strict)

prep._report = report
with one_line_errors():
    prep.prepare(prep.DataSpec(name="c", root=sys.argv[1], cache_dir=sys.argv[2],
                               num_workers=2), CropSpec())
"""


def test_ctrl_c_while_preparing_is_one_line(kitti_object_root, tmp_path):
    root = tmp_path / "kitti"
    for part, suffix in (("image_2", ".png"), ("velodyne", ".bin"), ("calib", ".txt"),
                         ("label_2", ".txt")):
        (root / "training" / part).mkdir(parents=True)
        for i in range(8):
            name = f"{i:06d}{suffix}"
            (root / "training" / part / name).symlink_to(kitti_object_root / "training" / part
                                                         / name)
    assert_ctrl_c_is_one_line(CTRL_C, str(root), str(tmp_path / "cache"), timeout=120)
    assert not list((tmp_path / "cache").rglob("*.tmp"))


def assert_ctrl_c_is_one_line(script: str, *args: str, timeout: int) -> None:
    """Run `script`, which presses Ctrl-C itself, in a process group of its own: it ends
    with exit code 130 and one line, no traceback."""
    proc = subprocess.run([sys.executable, "-c", script, *args], capture_output=True,
                          text=True, timeout=timeout, start_new_session=True,
                          env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert proc.returncode == 130, proc.stderr[-3000:]
    lines = [ln for ln in proc.stderr.replace("\r", "\n").splitlines() if ln.startswith("error")]
    assert lines == ["error: interrupted (Ctrl-C); nothing half-written was left: run the "
                     "same command again to go on from the caches (a training run: "
                     "resume=<run folder>)"]
    assert "Traceback" not in proc.stderr and "KeyboardInterrupt" not in proc.stderr


CTRL_C_GENERATING = """
import os, signal, sys
signal.signal(signal.SIGINT, signal.default_int_handler)  # as CTRL_C
import cdr.synthetic.dataset as dataset
from cdr.errors import one_line_errors
from tests.synthetic_helpers import preset_params
real = dataset.map_unordered

def frames(*args, **kwargs):
    for n, frame in enumerate(real(*args, **kwargs), 1):
        if n == 1:  # the user presses Ctrl-C
            os.killpg(os.getpgid(0), signal.SIGINT)
        yield frame

dataset.map_unordered = frames
with one_line_errors():
    dataset.ensure_dataset(sys.argv[1], preset_params(), num_workers=2)
"""


def test_ctrl_c_while_generating_is_one_line(tmp_path):
    # after its first frame this process makes more while the pool starts (Ctrl-C while the
    # workers make them is as while preparing)
    root = tmp_path / "s"
    assert_ctrl_c_is_one_line(CTRL_C_GENERATING, str(root), timeout=180)
    assert not list(root.rglob("*.tmp"))
    assert not (root / "summary.json").exists()
