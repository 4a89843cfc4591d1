"""Run folders: a job started in the same second as another gets a folder of its own, and a
resumed run goes on in its own folder (cdr.experiment.resolvers.run_dir, hydra.run.dir)."""

from __future__ import annotations

import subprocess
import sys

from conftest import ROOT

from cdr.experiment.resolvers import run_dir


def _run_dir_in_a_new_process(new) -> str:
    """hydra.run.dir as a freshly started job resolves it."""
    code = f"from cdr.experiment.resolvers import run_dir; print(run_dir(None, {str(new)!r}))"
    return subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                          text=True, check=True).stdout.strip()


def test_jobs_started_in_the_same_second_get_their_own_folders(tmp_path):
    same_second = tmp_path / "runs" / "2026-12-18_23-43-00"
    first = _run_dir_in_a_new_process(same_second)
    second = _run_dir_in_a_new_process(same_second)
    third = _run_dir_in_a_new_process(same_second)
    assert [first, second, third] == [str(same_second), f"{same_second}_1", f"{same_second}_2"]
    assert all((tmp_path / "runs" / name).is_dir() for name in
               ("2026-12-18_23-43-00", "2026-12-18_23-43-00_1", "2026-12-18_23-43-00_2"))


def test_one_job_resolves_its_folder_the_same_every_time(tmp_path):
    new = str(tmp_path / "runs" / "2026-12-18_23-43-01")
    assert run_dir(None, new) == run_dir(None, new) == new
    assert sorted(p.name for p in (tmp_path / "runs").iterdir()) == ["2026-12-18_23-43-01"]


def test_a_resumed_run_goes_on_in_its_folder(tmp_path):
    old = tmp_path / "runs" / "2026-12-17_10-00-00"
    (old / ".hydra").mkdir(parents=True)
    (old / ".hydra" / "config.yaml").write_text("seed: 0\n")
    new = str(tmp_path / "runs" / "2026-12-18_23-43-02")
    assert run_dir(str(old), new) == str(old)
    assert not (tmp_path / "runs" / "2026-12-18_23-43-02").exists()
