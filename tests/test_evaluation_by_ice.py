import numpy as np
import pytest

from icenav.core.errors import EvaluationError
from icenav.core.geometry import rot_z, se3
from icenav.core.types import Trajectory
from icenav.evaluation.by_ice import errors_by_ice, labels_table
from icenav.evaluation.metrics import dissertation_errors


def _drive(stamps, speed, yaw_rate) -> Trajectory:
    """Planar poses driven at ``speed(t)`` m/s along the heading, turning at ``yaw_rate(t)`` rad/s
    (exact integration of each interval's arc)."""
    x = y = yaw = 0.0
    poses = [se3(rot_z(0.0), [0, 0, 0])]
    for a, b in zip(stamps[:-1], stamps[1:]):
        dt, m = b - a, 0.5 * (a + b)
        v, w = speed(m), yaw_rate(m)
        if abs(w) > 1e-12:
            x += v / w * (np.sin(yaw + w * dt) - np.sin(yaw))
            y -= v / w * (np.cos(yaw + w * dt) - np.cos(yaw))
        else:
            x += v * dt * np.cos(yaw)
            y += v * dt * np.sin(yaw)
        yaw += w * dt
        poses.append(se3(rot_z(yaw), [x, y, 0.0]))
    return Trajectory(np.asarray(stamps, float), np.array(poses))


def test_a_heading_bias_and_a_step_scale_are_put_on_the_ice_where_they_happened():
    # 20 s at 1 m/s turning 1 deg/s; under "platelet" (first 10 s) the estimate turns 1 % too fast, under
    # "multi-year" (last 10 s) it steps 2 % too long: +0.1 deg of heading and +2 % of path, each where it was
    w = np.radians(1.0)
    truth = _drive(np.linspace(0, 20, 1001), lambda t: 1.0, lambda t: w)
    est = _drive(np.linspace(0, 20, 201), lambda t: 1.0 if t < 10 else 1.02, lambda t: 1.01 * w if t < 10 else w)
    label_t = np.arange(0.05, 20, 0.1)
    ice = ["platelet" if t < 10 else "multi-year" for t in label_t]
    got = errors_by_ice(est, truth, label_t, ice)
    assert list(got) == ["platelet", "multi-year"]
    p, m = got["platelet"], got["multi-year"]
    assert p.seconds == pytest.approx(10.0) and m.seconds == pytest.approx(10.0)
    assert p.distance_m == pytest.approx(10.0, rel=1e-4) and p.turn_deg == pytest.approx(10.0, rel=1e-6)
    assert p.yaw_deg == pytest.approx(0.1, abs=1e-9) and abs(m.yaw_deg) < 1e-9
    assert abs(p.distance_error_pct) < 1e-3 and m.distance_error_pct == pytest.approx(2.0, abs=1e-3)
    # the heading errors over every ice type add up to the trajectory's final one (here also its largest)
    final = dissertation_errors(est, truth).max_accumulated["yaw"].metres_or_deg
    assert p.yaw_deg + m.yaw_deg == pytest.approx(final, abs=1e-9)


def test_only_the_truths_span_is_judged_and_bad_labels_say_so():
    truth = _drive(np.linspace(5, 15, 101), lambda t: 0.5, lambda t: 0.0)
    est = _drive(np.linspace(0, 20, 41), lambda t: 0.5, lambda t: 0.0)
    got = errors_by_ice(est, truth, np.array([0.0, 10.0]), ["first-year", "frazil"])
    assert sum(v.seconds for v in got.values()) == pytest.approx(10.0)  # 5-15 s of the estimate's 0-20
    with pytest.raises(EvaluationError, match="no labelled frames"):
        errors_by_ice(est, truth, np.array([]), [])
    with pytest.raises(EvaluationError, match="covers 0"):
        errors_by_ice(est, _drive(np.linspace(30, 40, 11), lambda t: 0.5, lambda t: 0.0), np.array([0.0]), ["frazil"])
    header = ["camera", "index", "t", "ice_type"]
    rows = [["cam_fwd", "0", "0.1", "frazil"], ["cam_up", "1", "0.2", "platelet"], ["cam_up", "0", "0.1", "multi-year"]]
    t, kinds, cam = labels_table(header, rows, camera="cam_up")
    assert cam == "cam_up" and t.tolist() == [0.1, 0.2] and kinds == ["multi-year", "platelet"]
    assert labels_table(header, rows, camera="absent")[2] == "cam_fwd"  # else the first camera listed
    with pytest.raises(EvaluationError, match="ice_type"):
        labels_table(["camera", "t"], rows)


def test_the_terminal_line_names_each_ice_types_heading_error():
    from icenav.evaluate_run import by_ice_line, by_ice_markdown

    shares = {"platelet": {"yaw_deg": 0.1, "distance_error_pct": 0.0, "seconds": 10.0, "distance_m": 10.0, "turn_deg": 10.0},
              "multi-year": {"yaw_deg": -0.25, "distance_error_pct": 2.0, "seconds": 10.0, "distance_m": 10.0, "turn_deg": 0.0}}
    assert by_ice_line("fused", shares) == "fused        heading error gained by ice type (deg): platelet +0.10, multi-year -0.25"
    md = "\n".join(by_ice_markdown({"labels_of": "cam_up", "trajectories": {"fused": shares, "fls": {"error": "x"}}}))
    assert "| | platelet | multi-year |" in md and "| fused | +0.100 deg / 0.00 % | -0.250 deg / 2.00 % |" in md
    assert "fls" not in md.split("|---|")[-1]  # a trajectory that could not be judged has no row
    fwd = "\n".join(by_ice_markdown({"labels_of": "cam_fwd", "labels_see": "the ice in that camera's view",
                                     "trajectories": {"fused": shares}}))
    assert "the labels of `cam_fwd`: the ice in that camera's view" in fwd  # a forward camera's labels are ahead
    assert by_ice_markdown(None) == [] and by_ice_markdown({"labels_of": "c", "trajectories": {"fls": {"error": "x"}}}) == []
