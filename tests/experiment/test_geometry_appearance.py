"""Geometry against appearance: the head presets set what the head sees, the experiment
sweeps them, and the summary of `make geometry-appearance` (tables, paired comparisons, the
real-frame results, the figure) holds the numbers of the jobs it reads."""

from __future__ import annotations

import json

import pytest
from conftest import ROOT, compose
from omegaconf import OmegaConf

from cdr.experiment import geometry_appearance as ga
from cdr.experiment.specs import RunSpec
from cdr.experiment.sweep import BIN_NAMES


@pytest.mark.parametrize("head, box_inputs, image_features", [
    ("appearance", False, True), ("geometry", True, False), ("both", True, True)])
def test_a_head_preset_sets_what_the_head_sees(head, box_inputs, image_features, tmp_path,
                                               test_cache):
    spec = RunSpec.from_config(compose("train", [f"head={head}"], tmp_path, test_cache))
    assert (spec.module.box_inputs, spec.module.image_features) == (box_inputs, image_features)
    # a head without image features reads no crops
    assert spec.datamodule.with_crops is image_features


def test_the_default_head_is_the_papers_and_sim2real_keeps_its_geometry_head(tmp_path,
                                                                               test_cache):
    default = compose("train", [], tmp_path, test_cache).model
    assert (default.box_inputs, default.image_features) == (False, True)
    sim2real = compose("train", ["experiment=sim2real"], tmp_path, test_cache).model
    assert (sim2real.box_inputs, sim2real.image_features, sim2real.lr) == (True, False, 1e-3)


def test_the_experiment_sweeps_three_heads_over_the_learning_curves_sizes(tmp_path,
                                                                          test_cache):
    params = OmegaConf.load(ROOT / "conf" / "experiment" / "geometry_appearance.yaml"
                            ).hydra.sweeper.params
    assert params.head == "appearance,geometry,both"
    assert params["sampling.train_objects"] == "1500,3000,7000,14000,null"
    assert params.seed == "0,1,2"
    cfg = compose("train", ["experiment=geometry_appearance", "reproduce=synthetic"],
                  tmp_path, test_cache)
    spec = RunSpec.from_config(cfg)
    # the learning curve's training, the same for every head
    assert (spec.protocol.name, spec.sampling.strategy, spec.module.loss, spec.beta) == (
        "clean", "none", "wkld", 0.99)
    assert spec.prepare.data.name == "synthetic" and spec.fast_path


def _block(weighted: float, n: int = 10) -> dict:
    return {"n": n, "mae_weighted": weighted, "mae_unweighted": weighted + 1.0,
            "per_class": {"car": {"mae": weighted, "count": n}},
            "per_bin": {b: {"mae": weighted if b == BIN_NAMES[1] else None,
                            "count": n if b == BIN_NAMES[1] else 0} for b in BIN_NAMES}}


def _job(sweep, number: int, overrides: dict, weighted: float, objects: int = 900,
         sha: str = "abc", prior: float = 6.0) -> None:
    folder = sweep / str(number)
    (folder / ".hydra").mkdir(parents=True)
    (folder / ".hydra" / "overrides.yaml").write_text(
        "".join(f"- {k}={v}\n" for k, v in overrides.items()))
    (folder / "metrics.json").write_text(json.dumps({
        "metrics": {**_block(weighted), "baseline": _block(7.0, 5), "prior": _block(prior),
                    "prior_kitti": _block(prior + 0.5)},
        "run": {"trained": True, "checkpoint_sha256": sha,
                "balancing": {"train_objects": objects}}}))


def _real(sweep, number: int, weighted: float, sha: str = "abc") -> None:
    (sweep / str(number) / "real").mkdir()
    (sweep / str(number) / "real" / "metrics.json").write_text(json.dumps({
        "metrics": {**_block(weighted, 64), "baseline": {"n": 0}, "prior": _block(5.3, 64),
                    "prior_kitti": _block(5.9, 64)},
        "run": {"checkpoint_sha256": sha}}))


#: weighted MAE of seeds 0, 1, 2 per head: both − geometry = -0.1, +0.1, -0.3 at 1500
DETECTIONS = {("appearance", "1500"): [5.0, 5.2, 5.4], ("geometry", "1500"): [4.0, 4.1, 4.2],
              ("both", "1500"): [3.9, 4.2, 3.9], ("appearance", "null"): [3.5, 3.6, 3.7],
              ("geometry", "null"): [3.4, 3.4, 3.4], ("both", "null"): [3.3, 3.3, 3.5]}


@pytest.fixture
def folder(tmp_path):
    number = 0
    for (head, size), values in DETECTIONS.items():
        for seed, value in enumerate(values):
            _job(tmp_path / "detections", number, {"head": head, "sampling.train_objects": size,
                                                   "seed": seed},
                 value, objects=1498 if size == "1500" else 9000,
                 prior=6.5 if size == "1500" else 6.0)
            number += 1
    for number, (head, seed) in enumerate([(h, s) for h in ga.HEADS for s in range(3)]):
        _job(tmp_path / "detections-dummy", number, {"head": head, "sampling.train_objects":
                                                     "null", "seed": seed, "decoder": "dummy"},
             DETECTIONS[(head, "null")][seed] + 0.2, objects=9000)
    number = 0
    for head in ga.HEADS:
        for seed in range(3):
            for decoder in ga.DECODERS:
                _job(tmp_path / "labels", number, {"head": head, "sampling.train_objects":
                                                   "null", "seed": seed, "decoder": decoder},
                     3.0 + seed * 0.1, objects=9500, sha=f"s{number}")
                # the real frames: geometry 4.4, appearance 5.5, both 4.9 (+ 0.1 per seed)
                _real(tmp_path / "labels", number, {"geometry": 4.4, "appearance": 5.5,
                                                    "both": 4.9}[head] + seed * 0.1,
                      sha=f"s{number}" if number != 17 else "another checkpoint")
                number += 1
    return tmp_path


def test_the_summary_holds_the_jobs_numbers_and_the_paired_differences(folder):
    out = ga.summarise(folder)
    det = out["detections"]["results"]
    assert det["both/base/1500"]["weighted"] == pytest.approx([4.0, 0.17320508])
    assert det["geometry/base/null"]["runs"] == 3
    assert det["appearance/dummy/null"]["weighted"][0] == pytest.approx(3.8)
    paired = {r["setting"]: r for r in out["detections"]["paired_heads"]}
    # both − geometry at 1500, seed by seed: -0.1, +0.1, -0.3
    assert paired["both/base/1500"]["weighted"] == pytest.approx([-0.1, 0.2])
    assert paired["both/base/1500"]["weighted_lower"] == 2
    assert paired["appearance/base/1500"]["weighted"][0] == pytest.approx(1.1)
    assert paired["appearance/base/1500"]["weighted_lower"] == 0
    decoders = {r["setting"]: r for r in out["detections"]["paired_decoders"]}
    assert decoders["geometry/dummy/null"]["weighted"] == pytest.approx([0.2, 0.0])
    assert set(decoders) == {f"{h}/dummy/null" for h in ga.HEADS}
    # the priors of the largest training set (their heights are fitted on each run's
    # training objects): the all-data jobs' 6.0, not the 1500-object jobs' 6.5
    assert out["detections"]["references"]["pinhole prior (training heights)"][
        "weighted"] == pytest.approx([6.0, 0.0])


def test_the_real_frames_are_summarised_beside_both_priors_from_the_tested_checkpoints(folder):
    out = ga.summarise(folder)
    real = out["real"]["results"]
    # job 17 (both, dummy, seed 2) was tested with another checkpoint: left out
    assert real["both/dummy/null"]["runs"] == 2
    assert real["geometry/base/null"]["weighted"][0] == pytest.approx(4.5)
    assert real["appearance/dummy/null"]["weighted"][0] == pytest.approx(5.6)
    refs = out["real"]["references"]
    assert refs["pinhole prior (training heights)"]["weighted"] == pytest.approx([5.3, 0.0])
    assert refs["pinhole prior (KITTI heights)"]["weighted"] == pytest.approx([5.9, 0.0])
    text = (folder / "summary.md").read_text()
    assert "## Label boxes, real frames (64 objects)" in text
    assert "| car | 64 |" in text  # per class, with the count
    assert f"| {BIN_NAMES[1]} | 64 |" in text


def test_untested_lists_the_label_box_jobs_without_results_of_their_checkpoint(folder):
    assert ga.untested(folder) == [folder / "labels" / "17"]
    (folder / "labels" / "3" / "real" / "metrics.json").unlink()
    assert ga.untested(folder) == [folder / "labels" / "3", folder / "labels" / "17"]


def test_the_figure_draws_one_line_per_head_with_the_references(folder, monkeypatch):
    drawn = {}
    real_plot = ga.curve_plot

    def spy(lines, *args, **kwargs):
        fig, drawn["lines"] = real_plot(lines, *args, **kwargs)
        return fig, drawn["lines"]

    monkeypatch.setattr(ga, "curve_plot", spy)
    out = ga.summarise(folder)
    assert (folder / "geometry_appearance.png").is_file() and out["figure"]
    lines = drawn["lines"]
    assert [x for x, _ in lines["geometry weighted"]] == [1498, 9000]
    assert [y for _, y in lines["geometry weighted"]] == pytest.approx([4.1, 3.4])
    assert [y for _, y in lines["both weighted"]] == pytest.approx([4.0, 3.3666667])
    assert "appearance weighted" in lines
    assert any(name.startswith("Monodepth2") for name in lines)
    assert any(name.startswith("pinhole prior") for name in lines)


def test_a_folder_without_the_sweeps_is_one_clear_error(tmp_path, capsys):
    with pytest.raises(SystemExit) as stopped:
        ga.main(["summary", str(tmp_path)])
    assert stopped.value.code == 2
    err = capsys.readouterr().err
    assert "make geometry-appearance" in err and "Traceback" not in err
    assert ga.main(["--help"]) == 0
    assert capsys.readouterr().out.startswith("Geometry against appearance (`make geometry-appearance")


def test_a_geometry_head_on_the_fast_path_reads_no_feature_store(tmp_path, test_cache):
    from cdr.experiment.run import run

    cfg = compose("train", ["experiment=demo_convnext", "data=synthetic_tiny", "head=geometry",
                            "fast_path=true", "backbone.freeze=true", "sampling.majority_size=20",
                            "trainer.max_epochs=1", "trainer.enable_progress_bar=false",
                            "threads=1", "logger=none"], tmp_path, test_cache)
    run(cfg)
    result = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert result["run"]["fast_path"] and "feature_store" not in result["run"]["timings"]
    assert result["metrics"]["n"] > 0


def test_feature_dropout_reaches_the_network_and_a_bad_value_is_one_line(tmp_path, test_cache):
    from cdr.errors import ConfigError
    from cdr.models.checkpoint import build_net

    spec = RunSpec.from_config(compose("train", ["head=both", "model.feature_dropout=0.3",
                                                 "backbone=convnext_demo"], tmp_path,
                                       test_cache))
    net = build_net(spec.module_kwargs([1.0] * 7))
    assert net.regression.dropout.p == 0.3
    with pytest.raises(ConfigError, match=r"model.feature_dropout: must be in \[0, 1\)"):
        RunSpec.from_config(compose("train", ["model.feature_dropout=1"], tmp_path, test_cache))


def test_another_sweep_of_a_box_source_joins_as_a_series_of_its_own(folder):
    for seed in range(3):  # both with feature dropout at all data, 0.2 below geometry
        _job(folder / "detections-feature-dropout", seed, {
            "head": "both", "sampling.train_objects": "null", "seed": seed,
            "model.feature_dropout": "0.5"}, DETECTIONS[("geometry", "null")][seed] - 0.2,
            objects=9000)
    out = ga.summarise(folder)
    name = "both, model.feature_dropout=0.5/base/null"
    assert out["detections"]["results"][name]["weighted"] == pytest.approx([3.2, 0.0])
    paired = {r["setting"]: r for r in out["detections"]["paired_heads"]}
    assert paired[name]["weighted"] == pytest.approx([-0.2, 0.0])
    assert paired[name]["weighted_lower"] == 3
    # the make target's series keep their names
    assert "both/base/null" in out["detections"]["results"]
    assert list(out["detections"]["results"]).index(name) > list(
        out["detections"]["results"]).index("both/dummy/null")
