"""Strict test mode: rank promotion raises, two CPU devices, warnings are errors (pyproject)."""

import os
import shutil
import tempfile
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

# One persistent compilation cache for the run's processes: tests compile the same programs
# (the tiny models' steps, the grid, the shipped model in every command a test starts) in both
# xdist workers, in many tests and in subprocesses. A fresh folder per run, made by the first
# process that loads this file (xdist's workers and the commands tests start inherit it, as
# JAX's own variables) and removed by it at the end.
_XLA_CACHE_VAR = "JAXFAULT_TEST_XLA_CACHE"
_OWN_XLA_CACHE = _XLA_CACHE_VAR not in os.environ
if _OWN_XLA_CACHE:
    os.environ[_XLA_CACHE_VAR] = tempfile.mkdtemp(prefix="jaxfault-tests-xla-")
os.environ["JAX_COMPILATION_CACHE_DIR"] = os.environ[_XLA_CACHE_VAR]
os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0.2"
jax.config.update("jax_compilation_cache_dir", os.environ[_XLA_CACHE_VAR])
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.2)


def pytest_sessionfinish(session, exitstatus):
    if _OWN_XLA_CACHE:
        shutil.rmtree(os.environ.pop(_XLA_CACHE_VAR), ignore_errors=True)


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


def tilted(xyz, pitch_deg, roll_deg):
    """`xyz` of a unit pitched and rolled on its mount, in the vehicle's frame."""
    p, r = np.radians(pitch_deg), np.radians(roll_deg)
    pitch = np.array([[np.cos(p), 0, np.sin(p)], [0, 1, 0], [-np.sin(p), 0, np.cos(p)]])
    roll = np.array([[1, 0, 0], [0, np.cos(r), -np.sin(r)], [0, np.sin(r), np.cos(r)]])
    return np.asarray(xyz, np.float64) @ (pitch @ roll).T
