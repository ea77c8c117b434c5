"""Sonar loop closures: revisit candidates, the registration's prior and check, the fusion's loop factors,
and the pipeline on a rendered spin that comes back to its start."""

import math

import numpy as np
import pytest
from typer.testing import CliRunner
from conftest import tiny_config

from icenav.cli import app
from icenav.config import FusionConfig
from icenav.core.errors import ConfigError, DatasetError
from icenav.core.geometry import matrix_to_euler_zyx, rot_z, se3, se3_inverse
from icenav.core.types import ALL_AXES, SONAR_AXES, Motion
from icenav.fusion import fuse
from icenav.io.dataset import Dataset
from icenav.io.odometry import read_sonar_odometry
from icenav.pipeline import find_sonar_loops, loops_table, run_fusion, run_sonar_odometry
from icenav.sim.mission import simulate
from icenav.sonar.geometry import SonarGeometry, flat_ice_points, project_to_polar
from icenav.sonar.odometry.tracks import predicted_tracks
from icenav.sonar.loops import LoopParams, check_loop, drift_sd, loop_candidates, register


def _poses(xy_yaw):
    return np.array([se3(rot_z(a), [x, y, 0.0]) for x, y, a in xy_yaw])


def test_predicted_tracks_follow_a_known_body_motion():
    """Ice points seen from the body before and after a known motion: the prediction from the first
    frame's polar coordinates lands on the second frame's, through the sonar's lever arm."""
    g = SonarGeometry.blueview_p900_45()
    alt = 2.3
    T_body0 = np.eye(4)
    T_bs = g.T_body_sensor
    P = flat_ice_points(g, T_body0 @ T_bs, T_bs[2, 3] - alt)[::10, ::8].reshape(-1, 3)  # ice alt above the sonar
    P = P[np.isfinite(P[:, 0])]
    motion = se3(rot_z(math.radians(4.0)), [0.3, -0.2, 0.0])
    r0, c0 = project_to_polar(g, T_body0 @ T_bs, P)
    r1, c1 = project_to_polar(g, motion @ T_bs, P)
    seen = (r0 >= 0) & (c0 >= 0) & (r1 >= 0) & (c1 >= 0)
    assert seen.sum() > 50
    got = predicted_tracks(g, np.column_stack([c0, r0])[seen], alt, motion)
    np.testing.assert_allclose(got, np.column_stack([c1, r1])[seen], atol=1e-6)
    # no motion: the features stay; a motion that takes the ice out of the fan: NaN, not a wrong place
    np.testing.assert_allclose(predicted_tracks(g, np.column_stack([c0, r0])[seen], alt, np.eye(4)),
                               np.column_stack([c0, r0])[seen], atol=1e-9)
    assert np.isnan(predicted_tracks(g, np.column_stack([c0, r0])[seen], alt, se3(rot_z(math.pi), [0, 0, 0]))).all()


def test_loop_candidates_find_the_return_of_a_spin_and_nothing_on_a_line():
    # a 360 deg spin on the spot in 1 deg steps, the dead reckoning 1.5 deg short at the end
    n = 361
    yaw = np.radians(np.arange(n) * (358.5 / 360.0))
    stamps = np.arange(n) * 0.2
    spin = _poses(np.column_stack([np.zeros(n), np.zeros(n), yaw]))
    c = loop_candidates(stamps, spin)
    assert c == [(0, n - 1)]  # the last frame, nearest in heading to the first
    assert loop_candidates(stamps, spin, LoopParams(max_yaw_deg=1.0)) == []  # 1.5 deg apart
    # a straight line never comes back; a long out-and-back lap does, once per every_s
    line = _poses(np.column_stack([np.arange(n) * 0.1, np.zeros(n), np.zeros(n)]))
    assert loop_candidates(stamps, line) == []
    x = np.concatenate([np.arange(181) * 0.2, 36.0 - np.arange(1, 181) * 0.2])
    lap = _poses(np.column_stack([x, np.full(n, 0.0), np.zeros(n)]))
    got = loop_candidates(stamps, lap)
    p = LoopParams()
    assert got and all(abs(x[i] - x[j]) <= p.max_distance and stamps[j] - stamps[i] >= p.min_gap_s for i, j in got)
    assert np.all(np.diff([stamps[j] for _, j in got]) >= p.every_s)
    assert min(abs(x[i] - x[j]) for i, j in got) < 0.01  # the nearest revisit is among them
    assert loop_candidates(stamps[:1], lap[:1]) == []


class _Stub:
    def __init__(self, motion, accepts_prior=True):
        self.motion, self.accepts_prior, self.priors, self.name = motion, accepts_prior, [], "stub"

    def estimate(self, img0, img1, t0, t1, altitude, prior=None):
        self.priors.append(prior)
        return self.motion


def test_register_tracks_from_the_coarse_motion_or_else_the_dead_reckoning():
    coarse_T, pred = se3(rot_z(0.01), [1.2, 0.0, 0.0]), se3(rot_z(0.0), [0.4, 0.0, 0.0])
    fine = _Stub(Motion(0.0, 9.0, coarse_T, SONAR_AXES.copy()))
    m = register(fine, _Stub(Motion(0.0, 9.0, coarse_T, SONAR_AXES.copy())), None, None, 0.0, 9.0, 2.0, pred)
    assert fine.priors[-1] is coarse_T and m.extra["loop_start"] == "stub"
    m = register(fine, _Stub(Motion.rejected(0.0, 9.0, "weak peak")), None, None, 0.0, 9.0, 2.0, pred)
    assert fine.priors[-1] is pred and m.extra["loop_start"] == "dead reckoning"
    register(fine, None, None, None, 0.0, 9.0, 2.0, pred)
    assert fine.priors[-1] is pred
    blind = _Stub(Motion(0.0, 9.0, coarse_T, SONAR_AXES.copy()), accepts_prior=False)
    register(blind, None, None, None, 0.0, 9.0, 2.0, pred)
    assert blind.priors == [None]


def test_check_loop_rejects_weak_and_implausible_registrations():
    p = LoopParams()
    pred = se3(rot_z(math.radians(-1.0)), [0.02, 0.01, 0.0])
    spin = _poses([(0, 0, math.radians(k)) for k in range(361)])
    drift = drift_sd(spin, 0, 360, p)
    assert drift[2] > math.radians(p.drift_floor_deg + 3.0)  # 1 % of the 360 deg turned
    cov = np.diag([1e-6, 1e-6, 1e6, 1e6, 1e6, np.radians(0.02) ** 2])
    near = Motion(0.0, 72.0, se3(rot_z(math.radians(-1.5)), [0.0, 0.0, 0.0]), SONAR_AXES.copy(), True, 300, cov, True)
    ok = check_loop(near, pred, drift, p)
    assert ok.valid and 0 < ok.extra["loop_chi2"] < p.gate
    assert drift[0] == pytest.approx(p.drift_floor_m + 360 * p.drift_m_per_deg)
    far = Motion(0.0, 72.0, se3(rot_z(math.radians(-1.0)), [2.0, 0.0, 0.0]), SONAR_AXES.copy(), True, 300, cov, True)
    bad = check_loop(far, pred, drift, p)
    assert not bad.valid and "disagrees with the odometry" in bad.reason and near.valid and far.valid
    weak = Motion(0.0, 72.0, pred, SONAR_AXES.copy(), True, 40, cov, True)
    assert "too few inliers" in check_loop(weak, pred, drift, p).reason
    rejected = Motion.rejected(0.0, 72.0, "too few tracks")
    assert check_loop(rejected, pred, drift, p).reason == "too few tracks"


RATE = math.radians(5.0)  # rad/s, a turn on the spot


def _spin(bias: float, duration=72.2, son_rate=5.0, cam_rate=10.0, son_offset=0.04, cam_offset=0.013):
    """A turn on the spot read by both sensors ``bias`` long (a yaw-scale error, as relief gives the
    sonar), with their covariances; the truth turns RATE."""
    def rel(a, b, k=1.0):
        return se3(rot_z(RATE * (b - a) * k), [0.0, 0.0, 0.0])

    son_cov = np.diag([1e-6, 1e-6, 1e6, 1e6, 1e6, np.radians(0.01) ** 2])
    cam_cov = np.diag([1e-6, 1e-6, 1e-6, np.radians(0.01) ** 2, np.radians(0.01) ** 2, np.radians(0.01) ** 2])
    ss, cs = np.arange(son_offset, duration, 1 / son_rate), np.arange(cam_offset, duration, 1 / cam_rate)
    son = [Motion(a, b, rel(a, b, 1 + bias), SONAR_AXES.copy(), True, 400, son_cov, True) for a, b in zip(ss[:-1], ss[1:])]
    cam = [Motion(a, b, rel(a, b, 1 + bias), ALL_AXES.copy(), True, 400, cam_cov, True) for a, b in zip(cs[:-1], cs[1:])]
    loop = Motion(ss[0], ss[-1], rel(ss[0], ss[-1]), SONAR_AXES.copy(), True, 300, son_cov * [1, 1, 1, 1, 1, 4], True)
    return son, cam, loop


def _yaw_errors(traj):
    t0 = traj.stamps[0]
    est = np.unwrap([matrix_to_euler_zyx(P)[0] for P in traj.poses])
    return np.abs(est - RATE * (traj.stamps - t0))


@pytest.mark.parametrize("with_camera", [False, True])
def test_a_loop_factor_takes_a_scale_bias_out_of_a_spin(with_camera):
    """Both sensors read the turn 0.5 % long: without the loop the heading is 1.8 deg off at the end; the
    loop (the first sonar frame against the last, exact) spreads that back over the spin, though the
    nodes sit at the camera's stamps (the loop's ends are carried there by the sonar's twist)."""
    son, cam, loop = _spin(0.005)
    cam = cam if with_camera else []
    plain = _yaw_errors(fuse(son, cam, FusionConfig(), covariances=False).trajectory)
    r = fuse(son, cam, FusionConfig(), covariances=False, loops=[loop])
    closed = _yaw_errors(r.trajectory)
    assert r.loops == 1 and math.degrees(plain.max()) > 1.7
    # a constant bias is spread evenly: what is left is the loop's share of the uncertainty, here its
    # (0.02 deg)^2 against the chain's 360 x (0.01 deg)^2: 1.1 % of the error at the end
    assert closed.max() < 0.02 * plain.max() and closed.argmax() >= len(closed) - 2
    off = fuse(son, cam, FusionConfig(loops=False), covariances=False, loops=[loop])
    assert off.loops == 0 and np.allclose(_yaw_errors(off.trajectory), plain)
    isam = fuse(son, cam, FusionConfig(smoother="isam2"), covariances=False, loops=[loop])
    assert np.abs(isam.trajectory.poses - r.trajectory.poses).max() < 1e-5
    # a rejected loop is counted, not used
    bad = Motion.rejected(loop.t0, loop.t1, "too few inliers")
    rb = fuse(son, cam, FusionConfig(), covariances=False, loops=[bad])
    assert rb.loops == 0 and rb.dropped["loops rejected by their check"] == 1


def test_the_loop_tells_which_sensor_to_believe_on_a_spin():
    """The sonar reads the first half of the spin 1 % long (relief under its fan) and claims half the
    camera's yaw sd; the camera is right.  The loop finds the sonar's chain 1.8 deg off against a claimed
    0.19 deg and the camera's on it: the sonar's yaw variances over the loop are scaled until its miss is
    one sigma, and the fused heading follows the camera, no longer a weighted mean of the two."""
    from icenav.fusion.loops import loop_calibration

    son, cam, loop = _spin(0.0)
    half = son[len(son) // 2].t0
    son = [Motion(m.t0, m.t1, se3(rot_z(RATE * (m.t1 - m.t0) * (1.01 if m.t1 <= half else 1.0)), [0.0, 0.0, 0.0]),
                  m.axes, True, m.inliers, m.covariance, True) for m in son]
    cam = [Motion(m.t0, m.t1, m.T, m.axes, True, m.inliers, m.covariance * [1, 1, 1, 1, 1, 4], True) for m in cam]
    s2, c2, (cal,) = loop_calibration([loop], son, cam)
    miss = 0.01 * RATE * (half - son[0].t0)
    assert cal.sonar_off == pytest.approx(miss, rel=1e-6) and cal.camera_off == pytest.approx(0.0, abs=1e-9)
    chain_var = sum(m.covariance[5, 5] for m in son)
    assert cal.sonar_scale == pytest.approx((miss ** 2 - loop.covariance[5, 5]) / chain_var, rel=1e-6)
    assert cal.sonar_scale > 50 and cal.camera_scale == 1.0 and c2 is cam  # the camera left as it was
    assert s2[3].covariance[5, 5] == pytest.approx(son[3].covariance[5, 5] * cal.sonar_scale)
    assert s2[3].covariance[0, 0] == son[3].covariance[0, 0]  # yaw only
    plain = _yaw_errors(fuse(son, cam, FusionConfig(loop_calibration=False), covariances=False, loops=[loop]).trajectory)
    r = fuse(son, cam, FusionConfig(), covariances=False, loops=[loop])
    judged = _yaw_errors(r.trajectory)
    assert math.degrees(plain.max()) > 0.4 and judged.max() < 0.2 * plain.max()
    assert r.loop_calibration == [cal] and r.adaptation_summary()["loop_calibration"][0]["sonar_yaw_variance_scale"] > 50
    isam = fuse(son, cam, FusionConfig(smoother="isam2"), covariances=False, loops=[loop])
    assert np.abs(isam.trajectory.poses - r.trajectory.poses).max() < 1e-5


def test_a_chain_with_holes_is_not_judged_by_the_loop():
    """Where a sensor's valid pairs do not cover the loop's span, its chain misses the loop by the holes
    (which the fusion bridges with the other sensor): it is left unjudged."""
    from icenav.fusion.loops import loop_calibration

    son, _, loop = _spin(0.005)
    _, cam, _ = _spin(0.0)
    holed = [m if not 20.0 < m.t0 < 30.0 else Motion.rejected(m.t0, m.t1, "too few inliers") for m in cam]
    _, c2, (cal,) = loop_calibration([loop], son, holed)
    assert cal.camera_off is None and cal.camera_scale == 1.0 and c2 is holed
    assert cal.sonar_off is not None and cal.sonar_scale > 1.0
    # a wrong loop (both sensors agree, both 2 deg off it) judges nothing: scaling both would hand it the heading
    son, cam, loop = _spin(0.0)
    wrong = Motion(loop.t0, loop.t1, loop.T @ se3(rot_z(math.radians(2.0)), [0.0, 0.0, 0.0]), loop.axes, True, 300,
                   loop.covariance, True)
    s4, c4, (cw,) = loop_calibration([wrong], son, cam)
    assert cw.sonar_scale == cw.camera_scale == 1.0 and "against the loop" in cw.note and s4 is son and c4 is cam
    assert abs(cw.sonar_off) > math.radians(1.0) and abs(cw.camera_off) > math.radians(1.0)
    # missing it on opposite sides, the loop lies between them: both judged
    long_son, _, loop = _spin(0.005)
    _, short_cam, _ = _spin(-0.005)
    _, _, (cb,) = loop_calibration([loop], long_son, short_cam)
    assert cb.sonar_scale > 1.0 and cb.camera_scale > 1.0 and cb.note == "" and cb.sonar_off * cb.camera_off < 0
    # a rejected loop judges nothing
    s3, c3, found = loop_calibration([Motion.rejected(loop.t0, loop.t1, "no peak")], son, cam)
    assert found == [] and s3 is son and c3 is cam


def test_loops_need_a_smoother_that_keeps_the_earlier_node():
    son, cam, loop = _spin(0.005, duration=40.0)
    loop = Motion(son[0].t0, son[-1].t1, loop.T, loop.axes, True, 300, loop.covariance, True)
    with pytest.raises(ConfigError, match="fixed-lag"):
        fuse(son, cam, FusionConfig(smoother="fixed-lag"), covariances=False, loops=[loop])


@pytest.fixture(scope="module")
def rendered_spin(tmp_path_factory):
    """A 360 deg turn on the spot, 2 deg per sonar frame (128 beams, 12 m), sonar only."""
    cfg = tiny_config(kind="yaw", sonar_rate=5.0)
    cfg.cameras = []
    cfg.sonar.n_beams = 128
    cfg.sonar.range_max = 12.0
    cfg.trajectory.angle_deg = 360.0
    cfg.trajectory.yaw_rate_deg = 10.0
    root = tmp_path_factory.mktemp("spin")
    ds = Dataset(simulate(cfg, root / "ds"), check_images=False)
    run = root / "run"
    run_sonar_odometry(ds, run)
    return ds, run


def test_a_rendered_spin_closes_its_loop_and_the_fusion_uses_it(rendered_spin):
    ds, run = rendered_spin
    res = find_sonar_loops(ds, run)
    assert res["candidates"] >= 1 and res["valid"] >= 1 and res["csv"] == loops_table(run, "fls")
    truth = ds.truth_poses()
    for m in read_sonar_odometry(res["csv"]):
        assert m.valid and m.t1 - m.t0 > 30
        D = se3_inverse(truth.at(m.t0)) @ truth.at(m.t1)
        err = matrix_to_euler_zyx(m.T[:3, :3])[0] - matrix_to_euler_zyx(D[:3, :3])[0]
        assert abs(math.degrees(err)) < 0.05 and np.linalg.norm(m.T[:2, 3] - D[:2, 3]) < 0.01
    fused = run_fusion(run, ds.path)
    assert fused["loops"] == res["valid"]
    assert run_fusion(run, ds.path, FusionConfig(loops=False))["loops"] == 0


def test_loops_need_the_odometry_table(rendered_spin, tmp_path):
    ds, run = rendered_spin
    with pytest.raises(DatasetError, match="fls.csv.*icenav odometry sonar"):
        find_sonar_loops(ds, tmp_path / "empty-run")
    # the command line: one line each way
    r = CliRunner().invoke(app, ["loops", str(ds.path), "--out", str(tmp_path / "empty-run")])
    assert r.exit_code == 2 and "icenav odometry sonar" in r.output
    r = CliRunner().invoke(app, ["loops", str(ds.path), "--out", str(run)])
    assert r.exit_code == 0 and "revisits registered as loops" in r.output, r.output
    r = CliRunner().invoke(app, ["fuse", str(run)])
    assert r.exit_code == 0 and "loop closures" in r.output, r.output


def test_icenav_run_fuses_the_dive_again_with_its_loops(rendered_spin, tmp_path):
    """The streamed (fixed-lag) trajectory cannot take a loop back; the run then fuses the dive in batch
    with it: trajectories/fused_loops.tum beside fused.tum, and `icenav evaluate` scores both."""
    from icenav.config import RunConfig
    from icenav.evaluation.metrics import dissertation_errors
    from icenav.io.tum import read_tum
    from icenav.streaming import run_dive

    ds, _ = rendered_spin
    res = run_dive(ds.path, tmp_path / "run", RunConfig())
    assert res["loops"]["valid"] >= 1 and res["loops"]["used"] == res["loops"]["valid"]
    truth = ds.truth_poses()
    streamed = dissertation_errors(read_tum(tmp_path / "run" / "trajectories" / "fused.tum"), truth)
    closed = dissertation_errors(read_tum(tmp_path / "run" / "trajectories" / "fused_loops.tum"), truth)
    assert closed.max_accumulated["yaw"].percent < streamed.max_accumulated["yaw"].percent
    r = CliRunner().invoke(app, ["run", str(ds.path), "--out", str(tmp_path / "cli")])
    assert r.exit_code == 0 and "loop closures" in r.output and "fused_loops.tum" in r.output, r.output
    assert "the loops on each sensor's heading" in r.output and res["loops"]["calibration"][0]["camera_off_deg"] is None
    off = run_dive(ds.path, tmp_path / "off", RunConfig(fusion={"loops": False}))
    assert "loops" not in off and not (tmp_path / "off" / "trajectories" / "fused_loops.tum").exists()


def test_a_wrong_revisit_is_rejected_not_registered(rendered_spin):
    """Frames 90 deg apart, the dead reckoning saying they coincide: phase correlation finds no peak, LK
    from the wrong prior finds no agreement, and the pair is rejected with its reason."""
    from icenav.pipeline import sonar_estimator

    ds, _ = rendered_spin
    s = ds.sensors["fls"]
    fine, coarse = sonar_estimator(s, "lk-rigid"), sonar_estimator(s, "phase-correlation")
    k = int(round(90.0 / (10.0 / 5.0)))  # 2 deg per frame
    m = register(fine, coarse, s.read(0), s.read(k), float(s.stamps[0]), float(s.stamps[k]), 2.5, np.eye(4))
    m = check_loop(m, np.eye(4), np.array([0.1, 0.1, math.radians(1.0)]), LoopParams())
    assert not m.valid and m.reason


def test_evaluate_and_report_show_the_loops_against_the_truth(rendered_spin, tmp_path):
    """`icenav evaluate` scores each loop against the true motion between its frames (metrics.json,
    metrics.md, the terminal) and `icenav report` draws and lists them."""
    import json
    import shutil

    ds, run = rendered_spin
    mine = tmp_path / "run"
    shutil.copytree(run, mine)
    find_sonar_loops(ds, mine)
    r = CliRunner().invoke(app, ["evaluate", str(mine), "--truth", str(ds.path)])
    assert r.exit_code == 0 and "loops fls:" in r.output and "0 wrong" in r.output, r.output
    lp = json.loads((mine / "metrics.json").read_text())["loops"]["fls"]
    assert lp["valid"] >= 1 and lp["wrong"] == 0 and lp["candidates"] == len(lp["loops"])
    assert lp["position_error_max_m"] < 0.01 and lp["yaw_error_max_deg"] < 0.05  # as the registration test
    assert "## Loop closures" in (mine / "metrics.md").read_text()
    r = CliRunner().invoke(app, ["fuse", str(mine)])  # fusion/summary.yaml: what the loop said of the sonar
    assert r.exit_code == 0 and "the loops on each sensor's heading: 0-" in r.output and "sonar " in r.output, r.output
    r = CliRunner().invoke(app, ["report", str(mine), "--truth", str(ds.path)])
    assert r.exit_code == 0, r.output
    html = (mine / "report.html").read_text()
    assert 'id="loops"' in html and "loop closures (fls)" in html and (mine / "figures" / "loops_fls.png").is_file()
    assert "What the loops said of each sensor" in html and "yaw variance x" in html
