"""Stage 1, the placement (kinegrasp_cli.placement): opposing sites, palm pose, hand shape."""

from __future__ import annotations

import math

import helpers
import numpy as np
import pytest
from helpers import REPO, example1

from kinegrasp_cli.config import load_problem
from kinegrasp_cli.model import build_kinestatic
from kinegrasp_cli.placement import facing_shape, initial_placement, tips_crossed
from kinegrasp_cli.problem import GraspNLP, Stage
from kinegrasp_cli.settings import SolverSettings
from kinegrasp_cli.stages import run_stage


def test_crossed_tips_are_told_from_open_ones():
    model = build_kinestatic(example1())
    hand = model.hand
    closed = hand.kinematics(hand.neutral())  # mid-range: the tips are 0.9 mm past x = 0
    assert closed.p_HC[0, 0] < 0.0 < closed.p_HC[1, 0]
    assert tips_crossed(hand, closed, 0, (1,)) and tips_crossed(hand, closed, 1, (0,))
    opened = hand.kinematics(np.array([0.3, 0.0, 0.3, 0.0]))
    assert not tips_crossed(hand, opened, 0, (1,)) and not tips_crossed(hand, opened, 1, (0,))


def test_placements_without_alignment_draw_hands_whose_tips_do_not_cross():
    """Regression: Example 1's palm was turned by tips that had crossed in 87 of its 152
    placements (seed 0, 64 restarts), and 85 of those did not touch (2 of 65 others)."""
    model = build_kinestatic(example1())
    touched = {}
    default = SolverSettings().uncross_draws
    for draws in (0, default):
        settings = SolverSettings(uncross_draws=draws)
        rng = np.random.default_rng(7)
        crossed, touches = 0, 0
        for _ in range(24):
            place = initial_placement(model, rng, settings=settings)
            touch = GraspNLP(model, place.R0, place.align_axes, Stage(touch=True))
            lay = touch.layout
            kin = model.hand.kinematics(place.y0[lay.qt])
            # the thumb is the finger whose site the palm was turned to: either way round
            crossed += tips_crossed(model.hand, kin, 0, (1,))
            idx = np.arange(lay.size)
            run = run_stage(touch, touch.z_from_y(place.y0),
                            np.concatenate([idx[lay.pose], idx[lay.qt]]), "slsqp", 300,
                            1e-9, math.inf, optimise=False)
            touches += touch.worst_violation(run.z)[1] <= 1e-6
        touched[draws] = (crossed, touches)
    assert touched[0][0] >= 4  # mid-range draws cross often ...
    assert touched[default][0] == 0  # ... and are drawn again
    # most uncrossed placements touch, and more than when crossed ones are kept (measured on
    # one machine: 21 and 13 of 24; margins for another CPU's rounding)
    assert touched[default][1] >= 16 and touched[default][1] > touched[0][1]


def test_aligned_placements_pinch_across_a_principal_axis():
    """Regression: half of Example 2's placements took the thumb's site anywhere; those mostly
    landed on the flat faces, whose thin-axis pinch never balanced within μ."""
    model = build_kinestatic(load_problem(REPO / "configs" / "example2.yaml"))
    rng = np.random.default_rng(3)
    axes, aligned, drawn = [], [], []
    for _ in range(24):
        place = initial_placement(model, rng)
        lay = GraspNLP(model, place.R0, place.align_axes, Stage(touch=True)).layout
        M = model.surface.normals(np.stack([place.y0[g] for g in lay.gamma]))
        # the thumb's site: where a principal axis pierces the surface (normal ±e_k)
        aligned.append(float(np.max(np.abs(M))))
        axes.append(int(np.argmax(np.max(np.abs(M), axis=0))))
        drawn.append(place.axis)
    # (the site table's nearest is 0.987 or more; 8 of these 24 were below 0.98 when half
    # the sites were drawn anywhere)
    assert sum(a >= 0.97 for a in aligned) >= 22
    assert set(axes) == {0, 1, 2}  # every axis gets its turn
    assert set(drawn) == {0, 1, 2}  # and the placement says which it drew


def test_a_placement_that_draws_no_axis_says_none():
    model = build_kinestatic(example1())  # planar: no axis pinch
    rng = np.random.default_rng(0)
    assert all(initial_placement(model, rng).axis is None for _ in range(4))


def test_a_placement_avoids_the_axes_it_is_told_to():
    model = build_kinestatic(helpers.example2())
    rng = np.random.default_rng(1)
    assert {initial_placement(model, rng, frozenset({0, 2})).axis for _ in range(6)} == {1}
    # all three avoided: all three allowed again
    assert {initial_placement(model, rng, frozenset({0, 1, 2})).axis
            for _ in range(24)} == {0, 1, 2}


@pytest.mark.slow
@pytest.mark.parametrize("problem", ["example1", "example2"])
def test_facing_shape_fits_as_well_as_scipy_from_the_same_starts(problem):
    """The placement's hand shape (one box Levenberg-Marquardt fit per try) against scipy's
    trust-region least squares of the same facing conditions from the same 20 starts: as good
    a best fit, and a median no more than 2% worse (they end in the same basins mostly)."""
    from scipy.optimize import least_squares

    model = build_kinestatic(getattr(helpers, problem)())
    hand, L, span = model.hand, model.L, 1.5 * model.L
    B = tuple(range(1, model.n))

    def residual(q):  # finger 0's pad against the others' (placement.facing_shape)
        k = hand.kinematics(q)
        return np.concatenate([*(k.u_HC[c] + k.u_HC[0] for c in B),
                               [((k.p_HC[c] - k.p_HC[0]) @ k.u_HC[0] - span) / L for c in B]])

    lo, hi = hand.lower, hand.upper
    ours, scipys = [], []
    for seed in range(20):
        q = facing_shape(model, np.random.default_rng(seed), 0, B, span, tries=1)
        ours.append(0.5 * float(residual(q) @ residual(q)))
        x0 = np.random.default_rng(seed).uniform(lo, hi)  # the start facing_shape drew
        scipys.append(least_squares(residual, x0, bounds=(lo, hi)).cost)
    assert min(ours) <= min(scipys) + 1e-9
    assert np.median(ours) <= 1.02 * np.median(scipys) + 1e-9
