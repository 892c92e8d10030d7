"""The strict test mode that conftest.py promises is really on."""

import jax
import jax.numpy as jnp
import pytest


def test_two_cpu_devices():
    assert jax.device_count() == 2


def test_rank_promotion_raises():
    with pytest.raises(ValueError, match="jax_numpy_rank_promotion"):
        _ = jnp.ones((3, 2)) + jnp.ones((2,))
