"""Covariance consistency of odometry against truth: analytic cases with known answers."""

import numpy as np
import pytest

from icenav.core.geometry import euler_zyx_to_matrix, matrix_to_euler_zyx, se3, se3_inverse
from icenav.core.types import ALL_AXES, SONAR_AXES, Motion, Trajectory
from icenav.evaluation.consistency import GAUSSIAN_WITHIN_2SD_PCT, covariance_consistency, pair_errors


def _truth(n: int) -> Trajectory:
    """A vehicle surging 0.05 m and turning 0.01 rad per step, with a little roll and pitch."""
    poses, T = [], np.eye(4)
    for k in range(n):
        poses.append(T.copy())
        T = T @ se3(euler_zyx_to_matrix(0.01, 0.002 * np.sin(k), 0.001), [0.05, 0.0, 0.0])
    return Trajectory(np.arange(n, dtype=float), poses)


def _motions(truth: Trajectory, sd: np.ndarray, claimed: np.ndarray, seed: int = 0, axes=ALL_AXES) -> list[Motion]:
    """Each true step with an error drawn at ``sd`` per axis (x y z roll pitch yaw), claiming ``claimed``."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(len(truth) - 1):
        D = se3_inverse(truth.poses[k]) @ truth.poses[k + 1]
        e = rng.normal(0.0, sd)
        yaw, pitch, roll = matrix_to_euler_zyx(D[:3, :3])
        T = se3(euler_zyx_to_matrix(yaw + e[5], pitch + e[4], roll + e[3]), D[:3, 3] + e[:3])
        out.append(Motion(t0=float(k), t1=float(k + 1), T=T, axes=np.asarray(axes, bool).copy(),
                          covariance=np.diag(np.asarray(claimed, float) ** 2)))
    return out


SD = np.array([0.002, 0.003, 0.001, 1e-4, 2e-4, 3e-4])


def test_errors_at_the_claimed_covariance_give_unit_z():
    truth = _truth(4001)
    c = covariance_consistency(_motions(truth, SD, SD), truth, window=10)
    assert set(c) == {"x", "y", "z", "roll", "pitch", "yaw"}
    for a in c.values():
        assert a.pairs == 4000 and a.windows == 400
        assert a.rms_z == pytest.approx(1.0, abs=0.04)
        assert a.within_2sd_pct == pytest.approx(GAUSSIAN_WITHIN_2SD_PCT, abs=1.5)
        assert a.window_rms_z == pytest.approx(1.0, abs=0.1)  # independent errors: sums as claimed
        assert a.claimed_sd_rms == pytest.approx(a.error_rms, rel=0.04)


def test_a_claim_three_times_too_small_reads_three():
    truth = _truth(2001)
    c = covariance_consistency(_motions(truth, SD, SD / 3.0), truth)
    for a in c.values():
        assert a.rms_z == pytest.approx(3.0, rel=0.05)
        assert a.within_2sd_pct < 55.0  # |N(0, 9)| < 2: 49.5 %


def test_errors_that_cancel_pairwise_pass_over_a_window_not_per_pair():
    """Keyframe pairs: each pair's error is the difference of two fits' errors, so sums telescope."""
    truth = _truth(1001)
    ms = _motions(truth, np.zeros(6), SD / 4.0)
    rng = np.random.default_rng(3)
    fit = rng.normal(0.0, SD[5], len(ms) + 1)  # fit errors against the keyframe, yaw only
    for k, m in enumerate(ms):
        m.T[:3, :3] = m.T[:3, :3] @ euler_zyx_to_matrix(fit[k + 1] - fit[k], 0.0, 0.0)
    yaw = covariance_consistency(ms, truth, window=10)["yaw"]
    assert yaw.rms_z == pytest.approx(4.0 * np.sqrt(2.0), rel=0.1)  # per pair: sd sqrt(2) SD claimed SD/4
    # over 10 pairs: error sd sqrt(2) SD against a claimed sqrt(10) SD/4
    assert yaw.window_rms_z == pytest.approx(np.sqrt(2.0) * 4.0 / np.sqrt(10.0), rel=0.15)


def test_only_measured_axes_count():
    truth = _truth(101)
    ms = _motions(truth, SD, SD, axes=SONAR_AXES)
    for m in ms:
        m.covariance[2, 2] = m.covariance[3, 3] = m.covariance[4, 4] = np.nan  # as the sonar's tables read back
    ms[5].valid = False
    ms[6].covariance = None
    ms[7].scale_known = False  # its translation is a direction: rotation axes only
    c = covariance_consistency(ms, truth, window=200)
    assert set(c) == {"x", "y", "yaw"}
    assert c["x"].pairs == 97 and c["yaw"].pairs == 98
    assert c["yaw"].windows == 0 and c["yaw"].window_rms_z is None


def test_pairs_outside_the_truth_and_empty_input():
    truth = _truth(11)
    ms = _motions(truth, SD, SD)
    ms.append(Motion(t0=50.0, t1=51.0, covariance=np.eye(6)))  # after the truth ends
    e, v, used = pair_errors(ms, truth)
    assert len(e) == 10 and used.all()
    assert covariance_consistency([], truth) == {}
    with pytest.raises(ValueError, match="window 0"):
        covariance_consistency(ms, truth, window=0)


def test_fused_nodes_whose_drift_matches_their_sigmas_read_one():
    """Node errors drawn from the sigmas the nodes claim (a random walk's growing sd) give rms z ~1;
    the same errors against sigmas 4x too small read 4; nodes outside the truth do not count."""
    from icenav.evaluation.consistency import node_consistency
    from icenav.evaluation.metrics import truth_from_first

    truth = _truth(3001)
    t = truth.stamps
    gt = truth_from_first(truth, t)
    sd = np.column_stack([0.002 * np.sqrt(t + 1), 0.003 * np.sqrt(t + 1), 1e-4 * np.sqrt(t + 1)])
    rng = np.random.default_rng(7)
    err = rng.normal(0.0, sd)
    err[0] = 0.0
    est = gt + err
    c = node_consistency(t, est, sd, truth)
    assert set(c) == {"x", "y", "yaw"} and c["x"].pairs == 3001 and c["x"].window_rms_z is None
    for a in c.values():
        assert a.rms_z == pytest.approx(1.0, abs=0.05)
    small = node_consistency(t, est, sd / 4.0, truth)
    assert small["yaw"].rms_z == pytest.approx(4.0, rel=0.05)
    later = node_consistency(np.append(t, 5000.0), np.vstack([est, est[-1]]), np.vstack([sd, sd[-1]]), truth)
    assert later["x"].pairs == 3001  # the node after the truth's end is left out
    sd2 = sd.copy()
    sd2[:, 2] = np.nan  # a node table without yaw sigmas: no yaw figure
    assert "yaw" not in node_consistency(t, est, sd2, truth)
