"""Strict test mode: rank promotion raises, two CPU devices, warnings are errors (pyproject)."""

import os
from pathlib import Path

import jax
import numpy as np
import pytest
from hypothesis import HealthCheck, settings

import jaxfault

# As every jaxfault command does: the simulator's temporaries stop page-faulting.
jaxfault.keep_freed_memory()

# Two host devices so that sharding code paths run in every test session. Must happen before
# the first backend use.
jax.config.update("jax_num_cpu_devices", 2)
jax.config.update("jax_numpy_rank_promotion", "raise")

settings.register_profile(
    "jaxfault",
    max_examples=25,
    deadline=None,  # the first example of a shape includes XLA compilation
    suppress_health_check=[HealthCheck.too_slow],
    derandomize=True,
)
settings.load_profile("jaxfault")


def _find_realdata() -> Path:
    """$JAXFAULT_REALDATA, else ../shared/realdata beside the checkout, else /work/shared."""
    if "JAXFAULT_REALDATA" in os.environ:
        return Path(os.environ["JAXFAULT_REALDATA"])
    beside = Path(__file__).resolve().parents[2] / "shared" / "realdata"
    return beside if beside.is_dir() else Path("/work/shared/realdata")


REALDATA = _find_realdata()


@pytest.fixture(scope="session")
def realdata() -> Path:
    """The folder of real sweeps (../shared/realdata); tests that need it skip, saying why."""
    if not REALDATA.is_dir():
        pytest.skip(f"real sweeps not found at {REALDATA} (set JAXFAULT_REALDATA)")
    return REALDATA


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(0)
