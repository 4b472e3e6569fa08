"""Shared fixtures. Real data lives in ../shared/data beside the checkout; tests that need it
skip cleanly when it is absent."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

torch.set_num_threads(2)

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared" / "data"


@pytest.fixture
def shared_data() -> Path:
    if not SHARED.is_dir():
        pytest.skip("../shared/data is not present")
    return SHARED


def _shared_folder(shared_data: Path, name: str) -> Path:
    p = shared_data / name
    if not p.is_dir():
        pytest.skip(f"../shared/data/{name} not present")
    return p


@pytest.fixture
def tum_slice(shared_data) -> Path:
    return _shared_folder(shared_data, "tum_fr1_rpy_head")


@pytest.fixture
def ecd_events(shared_data) -> Path:
    p = shared_data / "ecd_events_sample" / "events.txt"
    if not p.is_file():
        pytest.skip("ECD sample not present")
    return p


@pytest.fixture
def tum_300(shared_data) -> Path:
    return _shared_folder(shared_data, "tum_fr1_rpy_300")
