"""Shared fixtures: the robot is loaded once per test session."""

import pytest

from mjxplan import robot as robot_lib


@pytest.fixture(scope="session")
def go2():
    return robot_lib.load()
