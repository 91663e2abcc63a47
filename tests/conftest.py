"""Shared fixtures: the `device` fixture runs kernel tests on cpu and, where present, cuda:0."""

from __future__ import annotations

import os

import numpy as np
import pytest


def _devices() -> list[str]:
    from liswarm.device import init_warp

    wp = init_warp()
    names = ["cpu"]
    if wp.is_cuda_available():
        names.append("cuda:0")
    only = os.environ.get("LISWARM_TEST_DEVICES")  # e.g. "cuda:0" to test the GPU alone
    if only:
        names = [n for n in names if n in only.split(",")]
    return names


@pytest.fixture(params=_devices())
def device(request) -> str:
    """A Warp device name: every kernel test runs once per available device."""
    return request.param


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(1234)
