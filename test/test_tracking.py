"""Error coordinates e_d, e_h, e_c in the paper and slip-aware definitions (no ROS)."""

import math

from lhd_smpc.path import ReferencePath
from lhd_smpc.tracking import Tracker, tracking_errors
from lhd_smpc.vehicle import steady_articulation, VehicleParams
import numpy as np
import pytest

PARAMS = VehicleParams(l_f=0.6, l_r=0.8)
CENTER = np.array([11.0, -3.0])
RADIUS = 10.0


def kappa_ss(gamma, alpha, beta):
    """Steady-turn curvature written out here, independently of vehicle.py (eq. 14, u = 0)."""
    return math.sin(gamma + beta - alpha) / (0.6 * math.cos(gamma - alpha) + 0.8 * math.cos(alpha))


@pytest.mark.parametrize('definition', ['paper', 'slip_aware'])
@pytest.mark.parametrize('direction', ['ccw', 'cw'])
def test_circle_errors_analytic(definition, direction):
    sign = 1.0 if direction == 'ccw' else -1.0
    path = ReferencePath.circle(CENTER, RADIUS, direction=direction)
    alpha, beta = 0.03, 0.05
    cases = ((0.4, 0.5, 0.1, 0.2), (2.5, -0.3, -0.2, -0.1), (-2.0, 1.2, 0.05, 0.0))
    for angle, outward, heading_offset, gamma in cases:
        x, y = CENTER + (RADIUS + outward) * np.array([math.cos(angle), math.sin(angle)])
        tangent = angle + sign * math.pi / 2
        errors = tracking_errors(path, x, y, tangent + heading_offset, gamma, PARAMS,
                                 alpha_hat=alpha, beta_hat=beta, definition=definition)
        # Outside a CCW circle is to the right (negative); outside a CW one to the left.
        assert errors.e_d == pytest.approx(-sign * outward, abs=1e-8)
        expected_e_h = heading_offset + (beta if definition == 'slip_aware' else 0.0)
        assert errors.e_h == pytest.approx(expected_e_h, abs=1e-9)
        assert errors.kappa_p == pytest.approx(sign / RADIUS, abs=1e-9)
        assert errors.e_c == pytest.approx(kappa_ss(gamma, alpha, beta) - sign / RADIUS,
                                           abs=1e-9)
        assert errors.definition == definition
        np.testing.assert_allclose(errors.as_array(), [errors.e_d, errors.e_h, errors.e_c])


def test_line_errors_signs():
    path = ReferencePath.line((0.0, 0.0), (20.0, 0.0))
    left = tracking_errors(path, 5.0, 0.7, 0.25, 0.1, PARAMS, definition='paper')
    assert left.e_d == pytest.approx(0.7)
    assert left.e_h == pytest.approx(0.25)  # pointing to the left of the path: positive
    assert left.e_c == pytest.approx(kappa_ss(0.1, 0.0, 0.0))  # articulated left: positive
    assert left.s == pytest.approx(5.0)
    right = tracking_errors(path, 12.0, -0.4, -0.3, -0.2, PARAMS, definition='paper')
    assert right.e_d == pytest.approx(-0.4)
    assert right.e_h == pytest.approx(-0.3)
    assert right.e_c == pytest.approx(kappa_ss(-0.2, 0.0, 0.0))
    assert right.e_c < 0.0


def test_heading_error_wraps_to_minus_pi_pi():
    path = ReferencePath.line((0.0, 0.0), (20.0, 0.0))
    errors = tracking_errors(path, 5.0, 0.0, 3.0 * math.pi - 0.1, 0.0, PARAMS,
                             definition='paper')
    assert errors.e_h == pytest.approx(math.pi - 0.1)
    errors = tracking_errors(path, 5.0, 0.0, math.pi - 0.05, 0.0, PARAMS, beta_hat=0.1,
                             definition='slip_aware')
    assert errors.e_h == pytest.approx(-math.pi + 0.05)
    reverse = tracking_errors(path, 5.0, 0.0, -math.pi, 0.0, PARAMS, definition='paper')
    assert reverse.e_h == pytest.approx(math.pi)


def test_curvature_error_vanishes_at_the_steady_articulation():
    path = ReferencePath.circle(CENTER, RADIUS)
    for alpha, beta in ((0.0, 0.0), (0.02, 0.04), (0.08, 0.09)):
        gamma = float(steady_articulation(1.0 / RADIUS, alpha, beta, PARAMS))
        errors = tracking_errors(path, *(CENTER + [0.0, -RADIUS]), 0.0, gamma, PARAMS,
                                 alpha_hat=alpha, beta_hat=beta)
        assert errors.e_c == pytest.approx(0.0, abs=1e-10)
        assert errors.e_d == pytest.approx(0.0, abs=1e-9)


def test_slip_aware_and_paper_differ_only_in_heading():
    path = ReferencePath.circle(CENTER, RADIUS)
    pose = (14.0, -12.0, 0.4, 0.15)
    paper = tracking_errors(path, *pose, PARAMS, alpha_hat=0.01, beta_hat=0.06,
                            definition='paper')
    aware = tracking_errors(path, *pose, PARAMS, alpha_hat=0.01, beta_hat=0.06)
    assert aware.definition == 'slip_aware'
    assert aware.e_d == paper.e_d and aware.e_c == paper.e_c
    assert aware.e_h - paper.e_h == pytest.approx(0.06)


def test_bad_inputs_are_refused():
    path = ReferencePath.line()
    with pytest.raises(ValueError, match='definition'):
        tracking_errors(path, 0.0, 0.0, 0.0, 0.0, PARAMS, definition='exact')
    with pytest.raises(ValueError, match='theta'):
        tracking_errors(path, 0.0, 0.0, math.nan, 0.0, PARAMS)
    with pytest.raises(ValueError, match='beta_hat'):
        tracking_errors(path, 0.0, 0.0, 0.0, 0.0, PARAMS, beta_hat=math.inf)
    with pytest.raises(ValueError, match='definition'):
        Tracker(path, PARAMS, definition='exact')


def test_tracker_keeps_progress_through_a_figure_eight_and_previews():
    path = ReferencePath.figure_eight((0.0, 0.0), half_length=10.0, half_width=5.0)
    tracker = Tracker(path, PARAMS, definition='paper')
    with pytest.raises(ValueError, match='no pose'):
        tracker.preview(2.0, 0.2, 10)
    previous = None
    for s in np.arange(path.length / 2 - 4.0, path.length / 2 + 4.0, 0.4):
        x, y = path.position(s) + 0.25 * np.array([-math.sin(path.heading(s)),
                                                  math.cos(path.heading(s))])
        errors = tracker.update(x, y, path.heading(s), 0.0)
        assert errors.s == pytest.approx(s, abs=1e-6)
        assert errors.e_d == pytest.approx(0.25, abs=1e-6)
        assert errors.e_h == pytest.approx(0.0, abs=1e-9)
        if previous is not None:
            assert errors.s - previous == pytest.approx(0.4, abs=1e-6)
        previous = errors.s
    s_k, xy, heading, curvature = tracker.preview(2.0, 0.2, 10)
    np.testing.assert_allclose(s_k, previous + 0.4 * np.arange(11), atol=1e-9)
    np.testing.assert_allclose(xy, path.position(s_k), atol=1e-12)
    # A bad pose is refused and the progress kept.
    with pytest.raises(ValueError, match='x'):
        tracker.update(math.nan, 0.0, 0.0, 0.0)
    assert tracker.progress == previous
    tracker.reset()
    assert tracker.progress is None
