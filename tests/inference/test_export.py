"""torch.export of CDR from frame and boxes to distances: the same distances as the eager
model on the real frames, a saved program that loads with its metadata, another camera's
frame size, and ONNX where its packages are installed."""

from __future__ import annotations

import json

import numpy as np
import pytest
import test_predict
import torch

from cdr.data.readers import read_image_rgb
from cdr.inference.box_sources import BoxSource
from cdr.inference.export import (
    OnnxUnavailable,
    example_inputs,
    export_onnx,
    export_program,
    load_program,
    onnx_status,
    program_metadata,
    save_program,
)
from cdr.inference.predictor import BoxInput, Predictor, read_focal_lengths
from cdr.training.module import CDRModule

#: the small trained model of test_predict (one per session)
trained_ckpt = test_predict.trained_ckpt
#: boxes per exported call: every shared frame has fewer; the rest is padding
N_BOXES = 12


def padded_inputs(image: np.ndarray, boxes: list, fx: float, fy: float, n: int):
    """One frame's inputs with its boxes padded to n by copies of the first box."""
    frame = torch.from_numpy(image).permute(2, 0, 1)[None].contiguous()
    corners = [b.corners for b in boxes] + [boxes[0].corners] * (n - len(boxes))
    return (frame, torch.tensor(corners, dtype=torch.int64), torch.zeros(n, dtype=torch.int64),
            torch.full((n,), fx), torch.full((n,), fy))


def test_exported_program_matches_eager_on_the_real_frames(kitti_object_root, trained_ckpt,
                                                            tmp_path):
    split = kitti_object_root / "training"
    predictor = Predictor.load(trained_ckpt)
    labels = BoxSource("labels", split / "label_2")
    frames = []
    for path in sorted((split / "image_2").glob("*.png")):
        image = read_image_rgb(path)
        boxes = labels.boxes(path.stem, image.shape[1], image.shape[0], lambda *a: None)
        frames.append((image, boxes, *read_focal_lengths(split / "calib" / f"{path.stem}.txt")))
    assert {f[0].shape for f in frames} == {(375, 1242, 3), (374, 1238, 3), (370, 1224, 3)}
    first = frames[0]
    program = export_program(predictor, *padded_inputs(*first, N_BOXES))
    path = save_program(program, tmp_path / "cdr.pt2",
                        program_metadata(predictor, padded_inputs(*first, N_BOXES)[0], N_BOXES))
    loaded, meta = load_program(path)
    assert meta["crop_side"] == 58 and meta["boxes"] == N_BOXES and meta["training_path"]
    run = loaded.module()
    for image, boxes, fx, fy in frames:
        eager = predictor(image, boxes, fx, fy)
        with torch.no_grad():
            distance, sigma = run(*padded_inputs(image, boxes, fx, fy, N_BOXES))
        n = len(boxes)
        np.testing.assert_allclose(distance[:n].numpy(), [o.distance for o in eager.objects],
                                   rtol=0, atol=1e-4)
        np.testing.assert_allclose(sigma[:n].numpy(), [o.sigma for o in eager.objects],
                                   rtol=1e-5)


def test_other_camera_exports_for_its_frame_size(trained_ckpt):
    predictor = Predictor.load(trained_ckpt)
    torch.manual_seed(0)
    image = torch.randint(0, 256, (720, 1280, 3), dtype=torch.uint8).numpy()
    boxes = [(100, 300, 260, 420), (900, 350, 1000, 400), (1200, 100, 1280, 700)]
    inputs = (torch.from_numpy(image).permute(2, 0, 1)[None].contiguous(),
              torch.tensor(boxes), torch.zeros(3, dtype=torch.int64),
              torch.full((3,), 900.0), torch.full((3,), 900.0))
    program = export_program(predictor, *inputs)
    eager = predictor(image, boxes, fx=900.0)
    assert eager.grid == (332, 187)
    with torch.no_grad():
        distance, _ = program.module()(*inputs)
    np.testing.assert_allclose(distance.numpy(), [o.distance for o in eager.objects], atol=1e-4)
    with pytest.raises(Exception):  # noqa: B017  (the program checks its static frame size)
        program.module()(torch.zeros(1, 3, 1080, 1920, dtype=torch.uint8), *inputs[1:])


def test_onnx_export_or_a_clear_skip(trained_ckpt, tmp_path):
    predictor = Predictor.load(trained_ckpt)
    inputs = example_inputs(1242, 375, 4)
    program = export_program(predictor, *inputs)
    reason = onnx_status()
    if reason:
        assert "not installed" in reason and "pip install" in reason
        with pytest.raises(OnnxUnavailable, match="ONNX export skipped"):
            export_onnx(program, inputs, tmp_path / "cdr.onnx")
        pytest.skip(reason)
    report = export_onnx(program, inputs, tmp_path / "cdr.onnx")
    assert (tmp_path / "cdr.onnx").stat().st_size > 0
    if report["checked"]:
        assert report["max_abs_diff_m"] < 1e-3, json.dumps(report)


def test_fixed_focal_lengths_hold_in_prediction_and_export(trained_ckpt, kitti_object_root):
    # the trained model as a protocol.focal=fixed ([authors]) checkpoint decodes with 0.58 and
    # 1.92 whatever the calibration: what the calib model gives for KITTI's 0.58·1242, 1.92·375
    module = CDRModule.load_from_checkpoint(trained_ckpt, focal="fixed")
    fixed = Predictor(module.net, module.with_sigma)
    calib = Predictor.load(trained_ckpt)
    image = read_image_rgb(kitti_object_root / "training" / "image_2" / "000001.png")
    assert image.shape == (375, 1242, 3)
    boxes = [BoxInput((600, 170, 681, 231)), BoxInput((100, 180, 220, 260))]
    kitti = [o.distance for o in calib(image, boxes, fx=0.58 * 1242, fy=1.92 * 375).objects]
    other_camera = [o.distance for o in calib(image, boxes, fx=700.0, fy=690.0).objects]
    assert abs(other_camera[0] / kitti[0] - 1) > 0.01
    for fx, fy in ((721.5377, 721.5377), (700.0, 690.0)):
        got = [o.distance for o in fixed(image, boxes, fx=fx, fy=fy).objects]
        np.testing.assert_allclose(got, kitti, rtol=1e-6)
    inputs = padded_inputs(image, boxes, 700.0, 690.0, 2)
    with torch.no_grad():
        distance, _ = export_program(fixed, *inputs).module()(*inputs)
    np.testing.assert_allclose(distance.numpy(), kitti, rtol=1e-5)
    assert program_metadata(fixed, inputs[0], 2)["focal"] == "fixed"
