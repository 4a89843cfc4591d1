"""A model that took no training step is not a result: its metrics.json
says "trained": false, and a sweep leaves it out of its figures and exits non-zero."""

from __future__ import annotations

import json
import shutil

from conftest import compose

from cdr.experiment.run import run
from cdr.experiment.sweep import collect

TINY = ["experiment=demo", "data=synthetic_tiny", "sampling.majority_size=20",
        "trainer.max_epochs=1", "trainer.enable_progress_bar=false", "logger=none", "threads=1"]


def test_an_untrained_model_is_marked_and_left_out_of_the_sweep_figures(tmp_path, test_cache):
    sweep = tmp_path / "sweep"
    for job, limit in (("0", "1.0"), ("1", "0")):
        override = f"+trainer.limit_train_batches={limit}"
        run(compose("train", [*TINY, override], tmp_path / job, test_cache))
        # laid out as a multirun's job folder
        shutil.copytree(tmp_path / job / "run", sweep / job)
        (sweep / job / ".hydra").mkdir()
        (sweep / job / ".hydra" / "overrides.yaml").write_text(f"- {override}\n")
    trained = [json.loads((sweep / job / "metrics.json").read_text())["run"]["trained"]
               for job in ("0", "1")]
    assert trained == [True, False]
    summary = collect(sweep)
    assert [job.status for job in summary.jobs] == ["finished", "untrained"]
    assert [job.folder.name for job in summary.failed] == ["1"]
    assert list(summary.classwise) == ["+trainer.limit_train_batches=1.0", "Monodepth2",
                                      "pinhole prior"]
    assert "1 job(s) did not finish" in (sweep / "sweep_results.md").read_text()
