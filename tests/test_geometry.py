"""geometry.py: SO(3) exp/log round trips, near the identity and near the angle π, where
log's formula changes branch (its axis from the symmetric part of R)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from kinegrasp_cli.geometry import (
    rotation_aligning,
    so3_exp,
    so3_left_jacobian_inverse,
    so3_log,
    so3_right_jacobian,
)


def _axes(k=12, seed=0):
    a = np.random.default_rng(seed).normal(size=(k, 3))
    a = np.vstack([a, np.eye(3), -np.eye(3)])  # the coordinate axes too: ties in diag(R)
    return a / np.linalg.norm(a, axis=1, keepdims=True)


@pytest.mark.parametrize("gap", [0.5, 1e-3, 1e-6, 1e-7, 1e-9, 0.0])
def test_log_inverts_exp_up_to_pi(gap):
    """Regression: the angle from acos of the trace was 4e-11 off near π, and sin θ of it
    made |log R| 1e-4 off at π − θ = 1e-6 (exp(log R) 5e-7 from R)."""
    theta = math.pi - gap
    for axis in _axes():
        R = so3_exp(theta * axis)
        phi = so3_log(R)
        assert np.linalg.norm(phi) == pytest.approx(theta, abs=1e-12)
        np.testing.assert_allclose(so3_exp(phi), R, atol=1e-9)
        if gap >= 1e-3:  # away from π the rotation vector is unique
            np.testing.assert_allclose(phi, theta * axis, atol=1e-9)
        else:  # at π, ±axis name the same rotation
            assert min(np.abs(phi - theta * axis).max(), np.abs(phi + theta * axis).max()) <= 2e-4


@pytest.mark.parametrize("theta", [0.0, 1e-12, 1e-7, 1e-3, 1.0, 3.0])
def test_log_inverts_exp_elsewhere(theta):
    for axis in _axes(seed=1):
        phi = so3_log(so3_exp(theta * axis))
        np.testing.assert_allclose(phi, theta * axis, atol=1e-12 + 1e-9 * theta)


def test_exp_is_a_rotation_near_pi():
    for axis in _axes(seed=2):
        R = so3_exp((math.pi - 1e-8) * axis)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-14)
        assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-14)


@pytest.mark.parametrize("theta", [1e-7, 0.5, 2.0, math.pi - 1e-3])
def test_right_jacobian_and_left_inverse_against_finite_differences(theta):
    h = 1e-6
    for axis in _axes(4, seed=3):
        phi = theta * axis
        Jr = so3_right_jacobian(phi)
        R = so3_exp(phi)
        # exp(phi + dphi) = exp(phi) exp(J_r dphi)
        fd = np.column_stack([so3_log(R.T @ so3_exp(phi + h * e)) / h for e in np.eye(3)])
        np.testing.assert_allclose(Jr, fd, atol=1e-5)
        # d log(exp(eps) R) / d eps = J_l^{-1}(phi)
        fd = np.column_stack([(so3_log(so3_exp(h * e) @ R) - so3_log(so3_exp(-h * e) @ R)) / (2 * h)
                              for e in np.eye(3)])
        np.testing.assert_allclose(so3_left_jacobian_inverse(phi), fd, atol=1e-5)


def test_rotation_aligning_opposite_and_near_opposite_vectors():
    for a in _axes(seed=4):
        for b in (-a, -a + 1e-9 * np.cross(a, [0.3, 0.5, 0.7])):
            b = b / np.linalg.norm(b)
            R = rotation_aligning(a, b)
            np.testing.assert_allclose(R @ a, b, atol=1e-7)
            np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-7)
