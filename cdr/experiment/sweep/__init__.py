"""Sweeps that end in the paper's figures.

After `python train.py -m <axis>=a,b seed=0,1,2,3,4` the sweep folder gets:
- `classwise.png`: MAE per class for each swept value, bars = mean over seeds with the
  sample standard deviation (ddof = 1) as error bars, the Monodepth2 baseline and the pinhole
  prior (training-split heights, the mean over every job: its heights are fitted per run)
  alongside;
- `distancewise.png`: MAE per distance bin, same series;
  both with each series' weighted and unweighted MAE (mean ± std) in the top-left corner;
- `sweep_results.csv` / `sweep_results.md`: mean ± std over seeds, with counts, and rows for
  the baseline and both pinhole priors (training-split and KITTI heights);
- a paired comparison across seeds in `sweep_results.md`: each series against the first,
  the difference of the weighted and unweighted MAE seed by seed (mean ± std, and on how
  many seeds the series is lower);
- `learning_curve.png` / `learning_curve.md` when the sweep is over `sampling.train_objects`
  alone (experiment=learning_curve): MAE against the training objects, references flat;
- `sweep_summary.json`: the jobs, which failed and why;
- `tensorboard/`: both figures as TensorBoard images.

`SweepCallback` does this at the end of a multirun (jobs that failed are listed and the
process exits non-zero); `python -m cdr.experiment.sweep collect <sweep folder>` rebuilds it
from whatever finished.

Modules: `jobs` (reading a sweep's jobs), `aggregate` (means and spreads per class and bin),
`paired` (the paired comparison), `curve` (the learning curve), `figures`, `tables`,
`thumbnails` (the docs' pictures of sweep folders) and `collect` (all of it for one folder);
`__main__` is the command line."""

from cdr.experiment.sweep.aggregate import BIN_NAMES
from cdr.experiment.sweep.collect import SweepSummary, collect
from cdr.experiment.sweep.jobs import Job, read_jobs

__all__ = ["BIN_NAMES", "Job", "SweepSummary", "collect", "read_jobs"]
