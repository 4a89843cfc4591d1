"""Fixtures the synthetic world's tests share."""

from __future__ import annotations

from pathlib import Path

import pytest

from cdr.synthetic import ensure_dataset
from tests.synthetic_helpers import preset_params


@pytest.fixture(scope="session")
def realism_world(tmp_path_factory) -> Path:
    """60 frames of the preset's world with another seed than the demo's: about 320 label
    objects and 150 detections with ground truth, to hold beside the real frames (generated
    once for test_synthetic.py and test_realism.py; the tests only read it)."""
    root = tmp_path_factory.mktemp("synthetic") / "realism-s1"
    ensure_dataset(root, preset_params(seed=1, frames=60), num_workers=2)
    return root
