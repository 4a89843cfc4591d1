"""Shared fixtures. Real data lives in ../shared beside the checkout (never copied here);
tests that need it skip with a clear reason when it is absent."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("CDR_SHARED", ROOT.parent / "shared"))
KITTI_OBJECT = SHARED / "data" / "kitti" / "object"
KITTI_RAW = SHARED / "data" / "kitti" / "raw"
MONODEPTH2_DISP = SHARED / "data" / "monodepth2" / "test_image_disp.npy"
GOLDEN = SHARED / "golden"


@pytest.fixture(scope="session", autouse=True)
def one_thread():
    """torch on one thread for the whole session: fastest for the tests' tiny networks, and
    immune to a busy machine's oversubscription of its cores (subprocesses get threads=1)."""
    import torch

    torch.set_num_threads(1)


def _need(path: Path) -> Path:
    if not path.exists():
        pytest.skip(f"needs {path} (the shared sample data beside the checkout; "
                    "set CDR_SHARED to its folder)")
    return path


@pytest.fixture(scope="session")
def kitti_object_root() -> Path:
    """../shared/data/kitti/object (holds training/)."""
    return _need(KITTI_OBJECT / "training").parent


@pytest.fixture(scope="session")
def kitti_raw_root() -> Path:
    return _need(KITTI_RAW / "2011_09_26")


@pytest.fixture(scope="session")
def golden_dir() -> Path:
    return _need(GOLDEN)


@pytest.fixture(scope="session")
def monodepth2_disp() -> Path:
    return _need(MONODEPTH2_DISP)


@pytest.fixture(scope="session")
def kitti_object_prepared(kitti_object_root, tmp_path_factory):
    """The 20 shared object-split frames prepared with label boxes ([clean] crops)."""
    from cdr.data.crops import CropSpec
    from cdr.data.prepare import DataSpec, prepare

    spec = DataSpec(name="kitti_object", root=str(kitti_object_root),
                    cache_dir=str(tmp_path_factory.mktemp("kitti_cache")), num_workers=0)
    return prepare(spec, CropSpec())


# ---- composed configs -------------------------------------------------------------------------

@pytest.fixture(scope="session")
def test_cache(tmp_path_factory) -> Path:
    """Generated synthetic data and prepared caches, shared by the session's tests
    (CDR_TEST_CACHE=<dir> keeps them across sessions)."""
    if os.environ.get("CDR_TEST_CACHE"):
        return Path(os.environ["CDR_TEST_CACHE"])
    return tmp_path_factory.mktemp("cache")


def compose(config_name: str, overrides: list[str], tmp_path: Path, cache_dir: Path):
    """A config composed as the entry point composes it, with its run folder and logs in
    tmp_path and caches in cache_dir."""
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir
    from hydra.core.hydra_config import HydraConfig
    from omegaconf import open_dict

    from cdr.experiment.resolvers import register_resolvers

    register_resolvers()

    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        cfg = hydra_compose(config_name, overrides=[
            f"paths.cache_dir={cache_dir}", f"paths.log_dir={tmp_path / 'logs'}", *overrides],
            return_hydra_config=True)
        HydraConfig().set_config(cfg)
        with open_dict(cfg):
            cfg.paths.output_dir = str(tmp_path / "run")
            del cfg["hydra"]
    return cfg


@pytest.fixture(scope="session")
def synthetic_tiny(tmp_path_factory, test_cache):
    """The synthetic_tiny preset, generated and prepared ([authors] crops): (cfg, Prepared)."""
    from cdr.experiment.run import prepare_data
    from cdr.experiment.specs import DataSettings

    cfg = compose("train", ["data=synthetic_tiny"], tmp_path_factory.mktemp("tiny"), test_cache)
    return cfg, prepare_data(DataSettings.from_config(cfg))


def RunIf(*, cuda: bool = False):  # noqa: N802  (a marker factory, used as @RunIf(...))
    """Skip a test unless the machine has what it needs (lightning-hydra-template's RunIf):
    `@RunIf(cuda=True)` runs only where torch sees a CUDA device."""
    import torch

    missing = []
    if cuda and not torch.cuda.is_available():
        missing.append("a CUDA device")
    return pytest.mark.skipif(bool(missing), reason=f"needs {', '.join(missing)}")


def link_raw_drive(kitti_raw_root: Path, raw: Path, drive: str) -> Path:
    """A copy of the shared raw day under `raw` (calibration, images and scans of `drive` as
    symlinks, so tests can add or damage files without touching ../shared); its day folder."""
    day = raw / kitti_raw_root.name
    day.mkdir(parents=True)
    for name in ("calib_cam_to_cam.txt", "calib_velo_to_cam.txt"):
        (day / name).symlink_to(kitti_raw_root / name)
    for sub in ("image_02/data", "velodyne_points/data"):
        (day / drive / sub).mkdir(parents=True)
        for f in (kitti_raw_root / drive / sub).iterdir():
            (day / drive / sub / f.name).symlink_to(f)
    return day


@pytest.fixture(scope="session")
def realism_world(tmp_path_factory) -> Path:
    """60 frames of the synthetic_tiny preset's world with another seed than the demo's:
    about 320 label objects and 150 detections with ground truth, to hold beside the real
    frames (generated once for tests/synthetic/test_synthetic.py and test_realism.py; the
    tests only read it)."""
    from cdr.synthetic import ensure_dataset
    from tests.synthetic_helpers import preset_params

    root = tmp_path_factory.mktemp("synthetic") / "realism-s1"
    ensure_dataset(root, preset_params(seed=1, frames=60), num_workers=2)
    return root
