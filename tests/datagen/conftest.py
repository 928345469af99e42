"""Fixtures of the datagen tests (chunks, observations, rewards, generate): the robot with its
spheres, analytic ESDFs."""

from __future__ import annotations

import numpy as np
import pytest

from planner.world.esdf import ESDF


@pytest.fixture(scope="session")
def robot_s():
    from planner.robot import load_robot

    return load_robot()


def _constant_esdf(value: float) -> ESDF:
    """Distance ``value`` everywhere (every sphere sees the same D_ESDF)."""
    return ESDF(np.array([-20.0, -20.0, -1.0]), 0.5, np.full((81, 81, 9), float(value)))


def _wall_esdf(x_wall: float) -> ESDF:
    """Free space for x < x_wall: D(p) = x_wall - p_x (exact under trilinear interpolation)."""
    res = 0.1
    origin = np.array([-5.0, -5.0, -0.5])
    xs = origin[0] + res * np.arange(101)
    vals = np.broadcast_to((x_wall - xs)[:, None, None], (101, 101, 31)).copy()
    return ESDF(origin, res, vals)


@pytest.fixture
def arm_home() -> np.ndarray:
    """A folded arm pose well inside every joint limit."""
    return np.array([0.0, 0.6, -0.9, 0.3, 0.0, 0.0])


@pytest.fixture(scope="session")
def constant_esdf():
    return _constant_esdf


@pytest.fixture(scope="session")
def wall_esdf():
    return _wall_esdf
