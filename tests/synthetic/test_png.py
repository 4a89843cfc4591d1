"""The generator's PNG encoder (cdr.synthetic.png) against libpng as OpenCV ships it: the same
bytes for the real KITTI frames in ../shared and for every case libpng treats apart (one
row, one column, an image small enough for a smaller zlib window), and the image back when
decoded."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from cdr.synthetic import ParamsError, check_params
from cdr.synthetic.png import encode_png
from tests.synthetic_helpers import preset_params


def libpng_bytes(rgb: np.ndarray, level: int) -> bytes:
    ok, png = cv2.imencode(".png", np.ascontiguousarray(rgb[:, :, ::-1]),
                           [cv2.IMWRITE_PNG_COMPRESSION, level])
    assert ok
    return png.tobytes()


def test_the_bytes_are_libpngs_for_the_real_kitti_frames(kitti_object_root):
    images = sorted((kitti_object_root / "training" / "image_2").glob("*.png"))
    assert len(images) == 20
    for path in images:
        rgb = cv2.cvtColor(cv2.imread(str(path)), cv2.COLOR_BGR2RGB)
        # the generator's level for all; a slow one (zlib's other algorithm) for the frames
        # of other sizes (1224 x 370, 1238 x 374)
        for level in (1, 6) if path.stem in ("000000", "000006") else (1,):
            assert encode_png(rgb, level) == libpng_bytes(rgb, level), (path.name, level)


def patterns(height: int, width: int) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(height * 10_000 + width)
    v, u, ch = np.ogrid[:height, :width, :3]
    return {"noise": rng.integers(0, 256, (height, width, 3), dtype=np.uint8),
            "flat": np.full((height, width, 3), 77, np.uint8),
            "ramp": ((3 * v + 2 * u + ch) % 256).astype(np.uint8),
            "faint noise": np.clip(128 + rng.normal(0, 3, (height, width, 3)), 0, 255)
            .astype(np.uint8),
            "blocks": np.kron(rng.integers(0, 256, (height // 4 + 1, width // 4 + 1, 3)),
                              np.ones((4, 4, 1)))[:height, :width].astype(np.uint8)}


@pytest.mark.parametrize("height, width", [
    (375, 1242),  # a KITTI frame: zlib's full window
    (32, 64),  # the generator's smallest image: 6 176 bytes filtered, a 2^13 window
    (41, 136),  # 16 769 bytes filtered: just over libpng's 16 384, the full window
    (40, 136),  # 16 360 bytes: just under, a 2^14 window in the header
    (20, 136),  # 8 180 bytes: within zlib's lookahead of 2^13
    (1, 500),  # one row: nothing above (no Up, Average, Paeth)
    (500, 1),  # one column: nothing to the left (no Sub, Average, Paeth)
    (1, 1),
    (2, 2),
])
@pytest.mark.parametrize("level", [1, 2, 9])
def test_the_bytes_are_libpngs_for_every_case_it_treats_apart(height, width, level):
    for name, rgb in patterns(height, width).items():
        assert encode_png(rgb, level) == libpng_bytes(rgb, level), name


def test_it_decodes_to_the_image():
    for name, rgb in patterns(50, 70).items():
        png = np.frombuffer(encode_png(rgb, 1), np.uint8)
        np.testing.assert_array_equal(cv2.imdecode(png, cv2.IMREAD_COLOR)[:, :, ::-1], rgb,
                                      err_msg=name)


def test_level_0_is_refused():
    # zlib's stored blocks depend on how the data is fed: they would not be libpng's
    with pytest.raises(ValueError, match="level 0: must be 1-9"):
        encode_png(np.zeros((32, 64, 3), np.uint8), 0)
    params = preset_params()
    params["image"]["png_compression"] = 0
    with pytest.raises(ParamsError, match="image.png_compression: must be >= 1, got 0"):
        check_params(params)
