"""Training and testing on the object split without split lists: the 20
shared KITTI frames, every one pool, are tested on held-out frames that no run trains on."""

from __future__ import annotations

import json

import numpy as np
from conftest import compose

from cdr.experiment.evaluate import evaluate
from cdr.experiment.run import run
from cdr.training.datamodule import held_out_keys


def test_without_split_lists_train_and_eval_test_the_same_held_out_keys(
        kitti_object_root, tmp_path):
    data = ["data=kitti_object", f"data.root={kitti_object_root}", "data.num_workers=0"]
    cache = tmp_path / "cache"
    cfg = compose("train", ["experiment=demo", *data, "sampling.majority_size=20",
                            "trainer.max_epochs=1", "trainer.enable_progress_bar=false",
                            "logger=none", "threads=1"], tmp_path / "train", cache)
    run(cfg)
    folder = tmp_path / "train" / "run"
    trained = json.loads((folder / "metrics.json").read_text())
    test_set = trained["run"]["test_set"]
    frames = sorted(p.stem for p in (kitti_object_root / "training" / "label_2").glob("*.txt"))
    assert len(frames) == 20
    # a fifth of the frames, chosen by the frames alone (not by the run's seed)
    assert test_set["source"] == "held-out frames" and len(test_set["held_out"]) == 4
    assert test_set["held_out"] == held_out_keys(frames) == held_out_keys(frames[::-1])
    assert set(test_set["held_out"]) <= set(frames)

    table = next(cache.rglob("objects.csv"))
    rows = np.loadtxt(table, delimiter=",", skiprows=1, usecols=(0, 1), dtype=str)
    frame_of = {int(i): f for i, f in rows}
    split = json.loads((folder / "split.json").read_text())
    assert {frame_of[i] for i in split["test"]} == set(test_set["held_out"])
    assert not {frame_of[i] for i in split["train"] + split["valid"]} & set(test_set["held_out"])
    held_objects = sum(f in test_set["held_out"] for f in frame_of.values())
    assert trained["metrics"]["n"] == held_objects == len(split["test"]) > 0

    for which, n in (("test", held_objects), ("pool", len(frame_of) - held_objects),
                     ("all", len(frame_of))):
        cfg = compose("eval", [f"ckpt={folder}", *data, f"split={which}"],
                      tmp_path / f"eval-{which}", cache)
        evaluate(cfg)
        tested = json.loads((tmp_path / f"eval-{which}" / "run" / "metrics.json").read_text())
        assert tested["metrics"]["n"] == n
        assert tested["run"]["test_set"] == test_set
    assert len(frame_of) == 64  # every labelled object of the seven classes
