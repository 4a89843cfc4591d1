"""KITTI readers and box sources: line endings, label field counts, RGB decoding, YOLO
detections (float64 corners, ceil, clip, strict threshold, COCO mapping)."""

import math

import cv2
import numpy as np
import pytest

from cdr.classes import COCO_TO_CLASS, KITTI_TYPE_TO_CLASS
from cdr.data.boxes import BoxDropped, detection_boxes, integer_box, label_boxes, read_labels
from cdr.data.kitti_object import list_frame_ids, object_frame
from cdr.data.readers import read_image_rgb, read_key_value_file, read_velodyne
from cdr.errors import DataError


def test_class_table_matches_the_paper():
    # authors' relabelling: COCO c -> c for c < 4, else c - 1 (airplane, COCO 4, unused)
    assert COCO_TO_CLASS == {0: 0, 1: 1, 2: 2, 3: 3, 5: 4, 6: 5, 7: 6}
    assert KITTI_TYPE_TO_CLASS["Van"] == KITTI_TYPE_TO_CLASS["Car"] == 2
    assert KITTI_TYPE_TO_CLASS["Tram"] == KITTI_TYPE_TO_CLASS["Train"] == 5
    assert KITTI_TYPE_TO_CLASS["Person_sitting"] == 0
    assert KITTI_TYPE_TO_CLASS["Bus"] == 4 and KITTI_TYPE_TO_CLASS["Motorcycle"] == 3
    assert "DontCare" not in KITTI_TYPE_TO_CLASS and "Misc" not in KITTI_TYPE_TO_CLASS


def test_lf_and_crlf_calib_and_labels_parse_alike(kitti_object_root):
    training = kitti_object_root / "training"
    assert b"\r\n" in (training / "calib" / "000010.txt").read_bytes()  # a CRLF frame
    assert b"\r\n" not in (training / "calib" / "000001.txt").read_bytes()
    crlf, lf = object_frame(kitti_object_root, "000010"), object_frame(kitti_object_root, "000001")
    assert crlf.P.shape == (3, 4) and crlf.fx == pytest.approx(721.5377)
    # same rig, same day: the CRLF file holds the same P2 as an LF one
    np.testing.assert_allclose(crlf.P, lf.P)
    labels = read_labels(training / "label_2" / "000010.txt")
    assert labels and all(isinstance(o.type, str) and not o.type.endswith("\r") for o in labels)


def test_every_shared_frame_parses(kitti_object_root):
    ids = list_frame_ids(kitti_object_root)
    assert ids == [f"{i:06d}" for i in range(20)]
    for frame_id in ids:
        frame = object_frame(kitti_object_root, frame_id)
        assert frame.velo_to_image().shape == (3, 4)
        assert len(read_velodyne(frame.velodyne_path)) > 100_000
        read_labels(frame.label_path)


def test_label_lines_with_15_or_16_fields(tmp_path):
    path = tmp_path / "000000.txt"
    path.write_text(
        "Car 0.00 0 1.55 614.24 181.78 727.31 284.77 1.57 1.73 4.15 1.00 1.75 13.22 1.62\n"
        "Pedestrian 0.00 1 -0.20 712.40 143.00 810.73 307.92 1.89 0.48 1.20 1.84 1.47 8.41 "
        "0.01 0.93\n")
    car, ped = read_labels(path)
    assert car.score is None and ped.score == pytest.approx(0.93)
    assert car.location == (1.00, 1.75, 13.22) and car.dimensions == (1.57, 1.73, 4.15)
    assert ped.occluded == 1


def test_a_14_field_label_line_names_file_and_line(tmp_path):
    path = tmp_path / "000000.txt"
    path.write_text("Car 0.00 0 1.55 614.24 181.78 727.31 284.77 1.57 1.73 4.15 1.00 1.75\n")
    with pytest.raises(DataError, match=r"000000.txt: line 1 has 13 fields"):
        read_labels(path)
    dropped = []
    assert read_labels(path, lambda reason, msg: dropped.append(reason)) == []
    assert dropped == ["bad_label"]


@pytest.mark.parametrize("suffix", [".png", ".jpg"])
def test_images_decode_as_rgb(tmp_path, suffix):
    bgr = np.zeros((40, 60, 3), dtype=np.uint8)
    bgr[10:30, 20:40] = (0, 0, 255)  # OpenCV writes BGR: this is pure red
    path = tmp_path / f"red{suffix}"
    cv2.imwrite(str(path), bgr)
    rgb = read_image_rgb(path)
    assert rgb.shape == (40, 60, 3)
    patch = rgb[15:25, 25:35].astype(int)
    assert (patch[..., 0] > 240).all() and (patch[..., 1:] < 15).all()


def test_a_real_frame_is_rgb(kitti_object_root):
    # KITTI daylight frames: the sky region (top rows) is bluer than it is red
    img = read_image_rgb(kitti_object_root / "training" / "image_2" / "000001.png")
    top = img[:40].reshape(-1, 3).mean(0)
    assert top[2] > top[0]


def test_corrupt_image_and_bad_velodyne_give_one_line(tmp_path):
    bad = tmp_path / "000000.png"
    bad.write_bytes(b"\x89PNG not really")
    with pytest.raises(DataError) as err:
        read_image_rgb(bad)
    assert str(err.value).startswith(str(bad)) and "\n" not in str(err.value)
    bin_path = tmp_path / "000000.bin"
    bin_path.write_bytes(b"\0" * 100)
    with pytest.raises(DataError, match="not a multiple of 16"):
        read_velodyne(bin_path)


def test_calib_parsing_keeps_text_values(tmp_path):
    path = tmp_path / "calib.txt"
    path.write_text("calib_time: 09-Jan-2012 13:57:47\r\nS_rect_02: 1.242000e+03 3.750000e+02\r\n")
    calib = read_key_value_file(path)
    assert calib["calib_time"] == "09-Jan-2012 13:57:47"
    np.testing.assert_array_equal(calib["S_rect_02"], [1242.0, 375.0])


# ---- boxes ----------------------------------------------------------------------------------

def test_boxes_are_ceiled_and_clipped():
    # ceil of every corner: 712.40 -> 713, 143.00 -> 143 (no float noise round-up)
    assert integer_box(712.40, 143.00, 810.73, 307.92, 1242, 375) == (713, 143, 811, 308)
    assert integer_box(614.0000000001, 181.0, 727.0, 284.0, 1242, 375) == (614, 181, 727, 284)
    # overshoots of up to 1 px are clipped
    assert integer_box(-0.9, -1.0, 1242.7, 376.0, 1242, 375) == (0, 0, 1242, 375)


def test_unusable_boxes_drop_the_object():
    with pytest.raises(BoxDropped) as err:
        integer_box(-5.0, 10.0, 50.0, 60.0, 1242, 375)
    assert err.value.reason == "box_outside_image"
    with pytest.raises(BoxDropped) as err:
        integer_box(100.2, 10.0, 100.9, 60.0, 1242, 375)  # both corners ceil to 101
    assert err.value.reason == "box_zero_area"


def test_yolo_detections(tmp_path):
    width, height = 1242, 375
    path = tmp_path / "000000.txt"
    path.write_text(
        "2 0.5 0.5 0.1 0.2 0.95\n"  # car, kept
        "5 0.25 0.5 0.1 0.2 0.81\n"  # bus: COCO 5 -> class 4
        "2 0.5 0.5 0.1 0.2 0.8\n"  # exactly at the threshold: dropped (strictly above)
        "9 0.5 0.5 0.1 0.2 0.99\n"  # traffic light: not a road agent
        "0 0.3 0.3 0.0 0.1 0.9\n")  # zero width
    drops = []
    boxes = detection_boxes(path, width, height, lambda r, m: drops.append((r, m)))
    assert [b.cls for b in boxes] == [2, 4]
    car = boxes[0]
    # float64 corners: x1 = (0.5 - 0.05) * 1242 = 558.9 -> 559; x2 = 0.55 * 1242 = 683.1 -> 684
    # y1 = 0.4 * 375 = 150 -> 150 (not 151: ceil(x - 1e-6)); y2 = 0.6 * 375 = 225 -> 225
    assert (car.x1, car.y1, car.x2, car.y2) == (559, 150, 684, 225)
    assert car.conf == 0.95 and car.label_type == "car" and car.box_source == "detections"
    assert [r for r, _ in drops] == ["below_threshold", "class_not_used", "box_zero_area"]
    assert str(path) in drops[-1][1] and "line 5" in drops[-1][1]
    assert math.isclose((0.5 - 0.1 / 2) * 1242, 558.9)


def test_label_boxes_map_types_and_skip_dontcare(kitti_object_root):
    path = kitti_object_root / "training" / "label_2" / "000001.txt"
    drops = []
    boxes = label_boxes(read_labels(path), 1242, 375, path, lambda r, m: drops.append(r))
    assert [b.label_type for b in boxes] == ["Truck", "Car", "Cyclist"]
    assert [b.cls for b in boxes] == [6, 2, 1]
    assert drops == ["type_not_used"] * 4  # four DontCare lines
    truck = boxes[0]  # 599.41 156.40 629.75 189.25 -> ceil
    assert (truck.x1, truck.y1, truck.x2, truck.y2) == (600, 157, 630, 190)
    assert truck.label_z == 69.44 and truck.occluded == 0
