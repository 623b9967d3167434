import warnings

import pytest
import torch

warnings.filterwarnings("ignore", category=DeprecationWarning)

#: a small world for fast tests (same generator, smaller sizes)
TINY_WORLD = dict(num_poses=60, landmarks_min=8, landmarks_max=24, max_visibility=8, edges_per_landmark=8)


@pytest.fixture(autouse=True)
def _threads():
    torch.set_num_threads(1)
    yield


@pytest.fixture
def tiny_world():
    return dict(TINY_WORLD)
