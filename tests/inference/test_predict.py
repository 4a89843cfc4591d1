"""Prediction on new images: real KITTI frames with label boxes, a checkpoint on its own, a
camera of another size, and bad input costing one line each."""

from __future__ import annotations

import csv
import json
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import lightning as L
import numpy as np
import pytest
import torch
from omegaconf import OmegaConf
from torch.utils.data import DataLoader

from cdr.data.boxes import BoxDropped
from cdr.data.readers import read_image_rgb
from cdr.errors import ConfigError, DataError
from cdr.experiment.predict import predict
from cdr.experiment.specs import PredictSpec
from cdr.inference.box_sources import BoxSource
from cdr.inference.folder import predict_folder
from cdr.inference.predictor import Predictor, working_grid
from cdr.inference.writers import CLASS_COLOURS
from cdr.training.batch import make_batch, meta_from_table
from cdr.training.module import CDRModule

ROOT = Path(__file__).resolve().parents[2]
TINY = {"name": "tiny_test", "widths": [8, 16, 32, 64], "depths": [1, 1, 1, 1],
        "layer_scale": 1.0, "freeze": False}
CROP = {"cfactor": 0.3, "rfactor": 2.0, "filter": "bicubic_aa", "padding": "clean",
        "box_norm": "frame"}


@pytest.fixture(scope="session")
def trained_ckpt(kitti_object_prepared, tmp_path_factory) -> Path:
    """A tiny WKLD model trained for a few steps on the real crops of the shared frames."""
    torch.set_num_threads(1)
    torch.manual_seed(0)
    table = kitti_object_prepared.load_table()
    crops = torch.from_numpy(kitti_object_prepared.load_crops("pool"))
    meta = meta_from_table(table)
    order = torch.randperm(len(crops), generator=torch.Generator().manual_seed(0))
    batches = [make_batch(meta, idx, crops=crops[idx]) for idx in order.split(32)]
    module = CDRModule(backbone=TINY, crop=CROP, class_weights=[1.0] * 7, lr=5e-3)
    trainer = L.Trainer(max_steps=12, logger=False, enable_checkpointing=False,
                        enable_progress_bar=False, enable_model_summary=False,
                        accelerator="cpu", default_root_dir=tmp_path_factory.mktemp("fit"))
    trainer.fit(module, DataLoader(range(len(batches)), batch_size=None,
                                   collate_fn=lambda i: batches[i]))
    path = tmp_path_factory.mktemp("ckpt") / "tiny.ckpt"
    trainer.save_checkpoint(path)
    return path


def training_path_distances(ckpt: Path, prepared) -> dict[tuple, float]:
    """Distances of every prepared object from the cached crops (the training path), keyed
    by (frame, box)."""
    module = CDRModule.load_from_checkpoint(ckpt).eval()
    table = prepared.load_table()
    batch = make_batch(meta_from_table(table), torch.arange(len(table["frame"])),
                       crops=torch.from_numpy(prepared.load_crops("pool")))
    with torch.no_grad():
        distance, _ = module(batch)
    boxes = zip(table["frame"], table["x1"], table["y1"], table["x2"], table["y2"])
    return {(f, int(a), int(b), int(c), int(d)): float(v)
            for (f, a, b, c, d), v in zip(boxes, distance)}


def test_predicts_every_real_frame_with_label_boxes(kitti_object_root, kitti_object_prepared,
                                                     trained_ckpt, tmp_path):
    split = kitti_object_root / "training"
    predictor = Predictor.load(trained_ckpt)
    summary = predict_folder(predictor, split / "image_2", BoxSource("labels", split / "label_2"),
                             tmp_path, calib=split / "calib")
    stems = sorted(p.stem for p in (split / "image_2").glob("*.png"))
    assert summary["written"] == len(stems) == 20 and summary["problems"] == []
    expected = training_path_distances(trained_ckpt, kitti_object_prepared)
    checked = 0
    for stem in stems:
        image = read_image_rgb(split / "image_2" / f"{stem}.png")
        result = json.loads((tmp_path / f"{stem}.json").read_text())
        rows = list(csv.DictReader((tmp_path / f"{stem}.csv").open()))
        picture = cv2.imread(str(tmp_path / f"{stem}.png"))
        assert picture.shape == image.shape
        assert len(rows) == len(result["objects"])
        # every label line of the seven classes is an object (KITTI frames lie inside)
        lines = (split / "label_2" / f"{stem}.txt").read_text().split("\n")
        n_used = sum(1 for line in lines if line.split()[:1] not in ([], ["DontCare"], ["Misc"]))
        assert len(result["objects"]) == n_used
        fx = float((split / "calib" / f"{stem}.txt").read_text().split("P2:")[1].split()[0])
        assert result["fx"] == pytest.approx(fx)
        for obj, row in zip(result["objects"], rows):
            assert obj["sigma_m"] > 0 and float(row["distance_m"]) == pytest.approx(
                obj["distance_m"], abs=1e-3)
            key = (stem, *obj["box"])
            if key in expected:  # objects with LIDAR ground truth are in the crop cache
                assert obj["distance_m"] == pytest.approx(expected[key], rel=1e-5)
                checked += 1
    assert checked >= 0.8 * len(expected)


def test_checkpoint_alone_and_run_folder(trained_ckpt, kitti_object_root, tmp_path):
    alone = tmp_path / "elsewhere" / "model.ckpt"
    alone.parent.mkdir()
    shutil.copy(trained_ckpt, alone)
    run = tmp_path / "run"
    (run / "checkpoints").mkdir(parents=True)
    shutil.copy(trained_ckpt, run / "checkpoints" / "last.ckpt")
    image = read_image_rgb(kitti_object_root / "training" / "image_2" / "000001.png")
    boxes = [(600.0, 170.0, 680.5, 230.2)]
    a = Predictor.load(alone)(image, boxes, fx=721.5377)
    b = Predictor.load(run)(image, boxes, fx=721.5377, fy=721.5377)
    assert a.objects[0].box == (600, 170, 681, 231)  # ceil'd
    assert a.objects[0].distance == b.objects[0].distance
    assert a.warnings == []  # KITTI's own camera


def square_frame(width=1920, height=1080, side=300):
    """A grey frame with a white side×side square centred at (960, 540)."""
    image = np.full((height, width, 3), 90, dtype=np.uint8)
    x0, y0 = width // 2 - side // 2, height // 2 - side // 2
    image[y0:y0 + side, x0:x0 + side] = 255
    return image, (x0, y0, x0 + side, y0 + side)


def test_other_camera_keeps_square_pixels_and_the_trained_crop_side(trained_ckpt):
    predictor = Predictor.load(trained_ckpt)
    image, box = square_frame()
    assert working_grid(1920, 1080, predictor.crop) == (332, 187)  # 1920·187/1080, rounded
    crops = predictor.crops(image, [box])
    assert crops.shape == (1, 3, 58, 58) == (1, 3, predictor.crop.side, predictor.crop.side)
    white = crops[0, 0].numpy() > 200
    rows, cols = np.flatnonzero(white.any(1)), np.flatnonzero(white.any(0))
    # 300 px at 187/1080 is 52 px in both directions, centred in the crop
    assert abs(len(rows) - 52) <= 1 and abs(len(cols) - 52) <= 1
    assert abs((rows[0] + rows[-1]) / 2 - 28.5) <= 1 and abs((cols[0] + cols[-1]) / 2 - 28.5) <= 1

    wide_fov = predictor(image, [box], fx=1000.0, fy=1000.0)
    assert len(wide_fov.objects) == 1 and np.isfinite(wide_fov.objects[0].distance)
    assert wide_fov.grid == (332, 187)
    assert len(wide_fov.warnings) == 1 and "0.48x" in wide_fov.warnings[0]
    # a focal length giving KITTI's 360 px per radian on the working grid: no warning
    assert predictor(image, [box], fx=1.92 * 1080).warnings == []


def test_python_api_refuses_a_box_outside_the_image(trained_ckpt):
    predictor = Predictor.load(trained_ckpt)
    image, _ = square_frame(640, 480, 100)
    with pytest.raises(BoxDropped, match="outside"):
        predictor(image, [(600, 100, 700, 200)], fx=500.0)
    with pytest.raises(ValueError, match="intrinsics"):
        predictor(image, [(10, 10, 50, 50)])


def test_bad_input_costs_one_line_each(trained_ckpt, kitti_object_root, tmp_path):
    split = kitti_object_root / "training"
    images, dets = tmp_path / "images", tmp_path / "detections"
    images.mkdir()
    dets.mkdir()
    shutil.copy(split / "image_2" / "000001.png", images / "good.png")
    (images / "notimage.png").write_text("this is text")
    (dets / "good.txt").write_text("2 0.5 0.5 0.1 0.2 0.95\n2 1.2 0.5 0.1 0.2 0.95\n")
    (dets / "orphan.txt").write_text("2 0.5 0.5 0.1 0.2 0.95\n")
    predictor = Predictor.load(trained_ckpt)
    summary = predict_folder(predictor, images, BoxSource("detections", dets), tmp_path / "out",
                             calib=split / "calib" / "000001.txt")
    problems = summary["problems"]
    assert len(problems) == 3 and all("\n" not in p for p in problems)
    assert sum("notimage.png" in p and "not a decodable image" in p for p in problems) == 1
    assert sum("orphan" in p and "without an image" in p for p in problems) == 1
    assert sum("good.txt" in p and "outside" in p for p in problems) == 1
    good = json.loads((tmp_path / "out" / "good.json").read_text())
    assert summary["written"] == 1 and len(good["objects"]) == 1

    listed = predict_folder(predictor, [images / "missing.png", images / "good.png"],
                            BoxSource("detections", dets), tmp_path / "out2", fx=721.5)
    assert listed["written"] == 1 and len(listed["problems"]) == 2
    assert "missing.png: image file is missing" in listed["problems"][0]


def test_json_boxes_round_trip_and_the_picture(trained_ckpt, tmp_path):
    predictor = Predictor.load(trained_ckpt)
    image, box = square_frame(1242, 375, 80)
    cv2.imwrite(str(tmp_path / "frame.png"), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
    (tmp_path / "boxes.json").write_text(json.dumps(
        {"frame.png": [{"box": list(box), "class": "truck", "conf": 0.9},
                       {"box": [1, 2, 3]}]}))
    first = predict_folder(predictor, tmp_path / "frame.png",
                           BoxSource("json", tmp_path / "boxes.json"), tmp_path / "a", fx=721.5)
    assert len(first["problems"]) == 1 and "object 2" in first["problems"][0]
    written = json.loads((tmp_path / "a" / "frame.json").read_text())
    assert written["objects"][0]["class"] == "truck" and written["objects"][0]["conf"] == 0.9
    # the written JSON is a box source too: the same distances again
    second = predict_folder(predictor, tmp_path / "frame.png", BoxSource("json", tmp_path / "a"),
                            tmp_path / "b", fx=721.5)
    again = json.loads((tmp_path / "b" / "frame.json").read_text())
    assert second["problems"] == [] and again["objects"] == written["objects"]
    picture = cv2.imread(str(tmp_path / "a" / "frame.png"))
    x1, y1, x2, y2 = box
    assert tuple(picture[(y1 + y2) // 2, x1]) == CLASS_COLOURS[6]  # the box edge, truck colour
    assert tuple(picture[y1 - 8, x1 + 2]) != tuple(image[y1 - 8, x1 + 2])  # the label above


def test_predict_entry_point(trained_ckpt, kitti_object_root, tmp_path):
    split = kitti_object_root / "training"
    images = tmp_path / "images"
    images.mkdir()
    for stem in ("000000", "000003"):
        shutil.copy(split / "image_2" / f"{stem}.png", images)
    out = tmp_path / "out"
    cmd = [sys.executable, str(ROOT / "predict.py"), f"ckpt={trained_ckpt}", f"images={images}",
           f"labels={split / 'label_2'}", f"calib={split / 'calib'}", f"out={out}",
           f"paths.log_dir={tmp_path / 'logs'}", "threads=1"]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert sorted(p.name for p in out.iterdir()) == [
        "000000.csv", "000000.json", "000000.png", "000003.csv", "000003.json", "000003.png",
        "summary.json"]
    # 18 label files without an image: one line each, in the summary
    assert len(json.loads((out / "summary.json").read_text())["problems"]) == 18


def test_predict_config_errors_name_the_key_or_file(tmp_path):
    base = {"ckpt": str(tmp_path / "none.ckpt"), "images": str(tmp_path), "detections": None,
            "labels": None, "boxes": None, "conf_threshold": 0.8, "calib": None, "fx": 700.0,
            "fy": None, "out": str(tmp_path / "out"), "draw": True, "device": "cpu",
            "threads": None}
    with pytest.raises(DataError, match="none.ckpt: checkpoint file is missing"):
        predict(PredictSpec.from_config(OmegaConf.create(base)))
    with pytest.raises(ConfigError, match="^fx: give fx"):
        predict(PredictSpec.from_config(OmegaConf.create({**base, "fx": None})))
    with pytest.raises(ConfigError, match="labels, boxes: give one box source"):
        predict(PredictSpec.from_config(OmegaConf.create({**base, "labels": "a", "boxes": "b"})))
    (tmp_path / "text.ckpt").write_text("not a checkpoint")
    with pytest.raises(DataError, match="text.ckpt: not a CDR checkpoint"):
        Predictor.load(tmp_path / "text.ckpt")


def test_calib_and_fx_together_are_refused(tmp_path):
    # both were once accepted silently (which one wins?)
    cfg = {"ckpt": str(tmp_path / "none.ckpt"), "images": str(tmp_path), "detections": None,
           "labels": None, "boxes": None, "conf_threshold": 0.8, "calib": "calib.txt",
           "fx": 700.0, "fy": None, "out": str(tmp_path / "out"), "draw": True,
           "device": "cpu", "threads": None}
    with pytest.raises(ConfigError, match=r"^calib, fx: give one source of focal lengths"):
        predict(PredictSpec.from_config(OmegaConf.create(cfg)))


def test_predict_exits_non_zero_when_nothing_is_written_and_strict_on_any_problem(
        trained_ckpt, kitti_object_root, tmp_path):
    # once, the exit code was 0 though no frame was written
    split = kitti_object_root / "training"
    images = tmp_path / "images"
    images.mkdir()
    (images / "notimage.png").write_text("this is text")

    def predict(*args):
        cmd = [sys.executable, str(ROOT / "predict.py"), f"ckpt={trained_ckpt}",
               f"images={images}", f"labels={split / 'label_2'}", f"calib={split / 'calib'}",
               f"out={tmp_path / 'out'}", f"paths.log_dir={tmp_path / 'logs'}", "threads=1",
               *args]
        return subprocess.run(cmd, capture_output=True, text=True, timeout=300)

    nothing = predict()
    assert nothing.returncode == 1, nothing.stderr[-2000:]
    assert nothing.stderr.splitlines()[-1].startswith("error: images: no frame written (1 images")
    # one good frame, and 19 label files without an image: written, but problems
    shutil.copy(split / "image_2" / "000000.png", images)
    (images / "notimage.png").unlink()
    strict = predict("strict=true")
    assert strict.returncode == 1, strict.stderr[-2000:]
    assert strict.stderr.splitlines()[-1].startswith("error: strict: 19 problems (")
    assert (tmp_path / "out" / "000000.json").is_file()


def test_a_model_with_box_inputs_takes_each_box_class(kitti_object_prepared, kitti_object_root,
                                                      tmp_path):
    from cdr.inference.export import example_inputs, export_program
    from cdr.inference.predictor import BoxInput

    torch.manual_seed(0)
    module = CDRModule(backbone=TINY, crop=CROP, class_weights=[1.0] * 7, lr=5e-3,
                       box_inputs=True, image_features=False)
    trainer = L.Trainer(max_steps=1, logger=False, enable_checkpointing=False,
                        enable_progress_bar=False, enable_model_summary=False,
                        accelerator="cpu", default_root_dir=tmp_path)
    table = kitti_object_prepared.load_table()
    batch = make_batch(meta_from_table(table), torch.arange(len(table["frame"])),
                       crops=torch.from_numpy(kitti_object_prepared.load_crops("pool")))
    trainer.fit(module, DataLoader([0], batch_size=None, collate_fn=lambda _: batch))
    trainer.save_checkpoint(tmp_path / "box.ckpt")
    predictor = Predictor.load(tmp_path / "box.ckpt")
    with torch.no_grad():
        expected, _ = CDRModule.load_from_checkpoint(tmp_path / "box.ckpt").eval()(batch)
    first = int(np.flatnonzero(table["frame"] == table["frame"][0])[0])
    stem = str(table["frame"][first])
    split = kitti_object_root / "training"
    image = read_image_rgb(split / "image_2" / f"{stem}.png")
    box = tuple(int(table[k][first]) for k in ("x1", "y1", "x2", "y2"))
    result = predictor(image, [BoxInput(box, int(table["cls"][first]))],
                       calib=split / "calib" / f"{stem}.txt")
    assert result.objects[0].distance == pytest.approx(float(expected[first]), rel=1e-5)
    with pytest.raises(ValueError, match="box 1 has no class"):
        predictor(image, [box], calib=split / "calib" / f"{stem}.txt")
    with pytest.raises(ConfigError, match="model.box_inputs"):
        export_program(predictor, *example_inputs(1242, 375, 2))
