"""Shared fixtures: the robot is loaded once per test session.

JAX's backends start here, with one CPU device: an entry point's ``main`` called in-process
(``cli.use_host_cores``) then keeps that device instead of giving this process one per core
for the tests after it. Tests of several CPU devices run in a subprocess."""

import jax
import pytest

from mjxplan import robot as robot_lib

jax.devices()


@pytest.fixture(scope="session")
def go2():
    return robot_lib.load()
