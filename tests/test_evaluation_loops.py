"""Loop closures against the truth (icenav.evaluation.loops): known errors on a synthetic revisit, the
metrics and report of a run that has loops."""

import math

import numpy as np
import pytest

from icenav.core.geometry import rot_z, se3, se3_inverse
from icenav.core.types import SONAR_AXES, Motion, Trajectory
from icenav.evaluation.loops import WRONG_M, loop_checks, loop_summary


def _truth():
    """Out 20 m east along x, a half turn, back: the vehicle passes t = 0 s's place again at t = 40 s,
    0.5 m to the side and turned by 180 deg."""
    stamps = np.arange(0.0, 41.0)
    poses = []
    for t in stamps:
        if t <= 20:
            poses.append(se3(rot_z(0.0), [t, 0.0, 0.0]))
        else:
            poses.append(se3(rot_z(math.pi), [40.0 - t, 0.5, 0.0]))
    return Trajectory(stamps, poses)


def _loop(truth, t0, t1, off=(0.0, 0.0, 0.0), valid=True, reason="", sd=(0.002, 0.002, math.radians(0.01))):
    D = se3_inverse(truth.at(t0)) @ truth.at(t1)
    T = se3(rot_z(off[2]) @ D[:3, :3], D[:3, 3] + [off[0], off[1], 0.0])  # off in x, y and yaw exactly
    cov = np.full((6, 6), np.nan)
    cov[np.ix_([0, 1, 5], [0, 1, 5])] = np.diag(np.square(sd))
    return Motion(t0=t0, t1=t1, T=T if valid else np.eye(4), axes=SONAR_AXES.copy(), scale_known=True, inliers=300 if valid else 12,
                  covariance=cov if valid else None, valid=valid, reason=reason)


def test_loop_checks_give_each_loops_error_and_call_the_far_ones_wrong():
    truth = _truth()
    right = _loop(truth, 0.0, 40.0, off=(0.002, -0.001, math.radians(0.02)))
    wrong = _loop(truth, 1.0, 39.0, off=(0.0, 2 * WRONG_M, 0.0))
    lost = _loop(truth, 2.0, 36.0, valid=False, reason="too few inliers (12)")
    checks = loop_checks([lost, wrong, right], truth)
    assert [c.t1 for c in checks] == [36.0, 39.0, 40.0]  # in time order
    c_lost, c_wrong, c_right = checks
    # the truth: t = 0 at x 0, t = 40 at x 0 and 0.5 m to the side, turned 180 deg
    assert c_right.true_distance_m == pytest.approx(0.5) and abs(c_right.true_turn_deg) == pytest.approx(180.0)
    # the error is in the body frame at t0 (heading east): x and y as offset
    assert c_right.error == pytest.approx((0.002, -0.001, 0.02), abs=1e-9)
    assert c_right.z == pytest.approx((1.0, -0.5, 2.0), abs=1e-6) and not c_right.wrong
    assert c_wrong.wrong and c_wrong.error[1] == pytest.approx(2 * WRONG_M)
    assert not c_lost.valid and c_lost.error is None and c_lost.z is None and not c_lost.wrong
    assert c_lost.reason == "too few inliers (12)" and c_lost.true_distance_m == pytest.approx(math.hypot(2.0, 0.5))
    s = loop_summary(checks)
    assert (s["candidates"], s["valid"], s["wrong"], s["rejected"]) == (3, 2, 1, 1)
    # the figures are the right loops' alone (the wrong one is counted, not averaged in)
    assert s["position_error_max_m"] == pytest.approx(math.hypot(0.002, 0.001))
    assert s["yaw_error_rms_deg"] == pytest.approx(0.02) and s["rms_z_yaw"] == pytest.approx(2.0)


def test_loops_outside_the_truth_are_reported_without_errors():
    truth = _truth()
    m = _loop(truth, 0.0, 40.0)
    late = Motion(t0=0.0, t1=60.0, T=m.T, axes=m.axes, scale_known=True, inliers=300, covariance=m.covariance, valid=True)
    (c,) = loop_checks([late], truth)
    assert c.true_distance_m is None and c.error is None and not c.wrong
    assert loop_summary([c]) == {"candidates": 1, "valid": 1, "wrong": 0, "rejected": 0}


def test_loops_markdown_and_figure(tmp_path):
    from icenav.evaluate_run import loops_line, loops_markdown
    from icenav.evaluation.figures import loops_figure

    truth = _truth()
    loops = [_loop(truth, 0.0, 40.0, off=(0.002, 0.0, 0.0)), _loop(truth, 2.0, 38.0, valid=False, reason="no peak")]
    checks = loop_checks(loops, truth)
    lp = {**loop_summary(checks), "loops": [c.as_dict() for c in checks]}
    md = "\n".join(loops_markdown({"fls": lp}))
    assert "## Loop closures" in md and "2 candidates, 1 valid, 0 wrong, 1 rejected" in md
    assert "| 0.00 | 40.00 | 0.500 | 180.00 | yes | 300 | 2.0 | 0.0 | 0.0 |  |  |" in md.replace("-180.00", "180.00")
    assert "| no | 12 | - | - | - |  | no peak |" in md
    assert loops_line("fls", lp).startswith("loops fls: 2 candidates")
    assert loops_markdown({}) == []
    out = loops_figure(truth, loops, tmp_path / "loops.png", truth=truth)
    assert out.is_file() and out.stat().st_size > 10_000
