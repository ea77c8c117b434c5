"""Configuration models (pydantic).  Every result folder gets the resolved config written beside it.

Units are SI inside; angles in configuration files and on the command line are degrees (the models
say so in their field names: ``*_deg``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from .core.errors import ConfigError


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", validate_assignment=True)


class EventConfig(_Model):
    kind: str = Field(description="ice-out-of-view | camera-dropout | sonar-no-returns")
    start: float = Field(ge=0, description="s from the start of the mission")
    duration: float = Field(gt=0, description="s")
    mode: str = Field("descend", description="ice-out-of-view: descend | pitch")
    depth: float = Field(16.0, gt=0, description="m added to the depth when descending")
    pitch_deg: float = Field(-35.0, description="pitch added when pitching away")
    ramp: float = Field(8.0, ge=0, description="s to ramp in and out")


class TrajectoryConfig(_Model):
    kind: str = "surge"
    distance: float = Field(600.0, gt=0, description="m, translation trajectories")
    angle_deg: float = Field(360.0, gt=0, description="yaw-only rotation")
    speed: float = Field(0.5, gt=0, description="m/s")
    yaw_rate_deg: float = Field(5.0, gt=0, description="deg/s, yaw-only")
    altitude: float = Field(2.5, gt=0, description="m below the ice")
    radius: float = Field(30.0, gt=0, description="m, s-curve semicircles")
    leg: float = Field(50.0, gt=0, description="m, lawnmower")
    spacing: float = Field(4.0, gt=0, description="m, lawnmower line spacing")
    roll_pitch_amplitude_deg: float = Field(0.0, ge=0, le=20)
    roll_pitch_period: float = Field(9.0, gt=0)
    current: tuple[float, float] = Field((0.0, 0.0), description="m/s drift (north, east)")
    heading_deg: float = 0.0
    events: list[EventConfig] = Field(default_factory=list)

    @field_validator("kind")
    @classmethod
    def _kind(cls, v):
        from .sim.trajectories import KINDS

        if v not in KINDS:
            raise ValueError(f"expected one of {', '.join(KINDS)}")
        return v


class CameraConfig(_Model):
    id: str
    tilt_deg: float = Field(90.0, ge=-90, le=90, description="90 = up-looking, 0 = forward")
    width: int = Field(640, ge=32, le=8192)
    height: int = Field(480, ge=32, le=8192)
    hfov_deg: float = Field(70.0, gt=5, lt=175)
    distortion_model: str = "radtan"
    distortion: list[float] = Field(default_factory=lambda: [-0.15, 0.05, 0.001, -0.0008, 0.0])
    position: tuple[float, float, float] = (0.4, 0.0, -0.1)
    rate: float = Field(10.0, gt=0, description="Hz")
    offset: float = Field(0.013, ge=0, description="s, first frame after the mission start")
    jitter: float = Field(0.002, ge=0, description="s, timestamp jitter (std)")
    structure: str = Field("none", description="none | frame | tether: the vehicle's own structure in view")
    lamp_power: float = Field(9.0, gt=0)
    exposure: float | None = Field(None, gt=0, description="default: 1.6 up-looking, 3.2 forward (more distant ice)")


class SonarConfig(_Model):
    id: str = "fls"
    enabled: bool = True
    n_beams: int = Field(256, ge=8, le=2048)
    fov_deg: float = Field(45.0, gt=1, lt=180)
    range_min: float = Field(1.0, gt=0)
    range_max: float = Field(20.0, gt=0)
    range_resolution: float = Field(0.0254, gt=0)
    elevation_aperture_deg: float = Field(20.0, gt=0, lt=90)
    tilt_deg: float = Field(30.0, ge=-90, le=90)
    position: tuple[float, float, float] = (0.6, 0.0, -0.15)
    rate: float = Field(2.0, gt=0, description="Hz")
    offset: float = Field(0.041, ge=0)
    jitter: float = Field(0.004, ge=0)
    gain: float = Field(480.0, gt=0)
    noise_floor: float = Field(0.5, ge=0)


class NavConfig(_Model):
    enabled: bool = True
    rate: float = Field(5.0, gt=0)
    depth_noise: float = Field(0.02, ge=0, description="m")
    altitude_noise: float = Field(0.03, ge=0, description="m")
    altitude_max: float = Field(30.0, gt=0, description="m; no altitude beyond")
    heading_bias_deg: float = 12.0
    heading_noise_deg: float = Field(3.0, ge=0)
    heading_walk_deg: float = Field(0.4, ge=0, description="deg per sqrt(s) random walk")


class WorldConfig(_Model):
    ice: str = "all"
    ice_draft: float = Field(3.0, gt=0, description="m, depth of the ice underside")
    relief_scale: float = Field(1.0, ge=0)
    texture_scale: float = Field(1.0, ge=0)
    block: float = Field(40.0, gt=2, description="m, region size of the all-ice layout")
    anomaly_spacing: float = Field(12.0, gt=0, description="m along the camera's view path")
    min_anomalies: int = Field(24, ge=0)
    origin_lat: float | None = -77.85
    origin_lon: float | None = 166.67

    @field_validator("ice")
    @classmethod
    def _ice(cls, v):
        from .sim.ice import ICE_TYPES

        if v != "all" and v not in ICE_TYPES:
            raise ValueError(f"expected all or one of {', '.join(ICE_TYPES)}")
        return v


class SimulationConfig(_Model):
    name: str = "custom"
    seed: int = 0
    trajectory: TrajectoryConfig = Field(default_factory=TrajectoryConfig)
    world: WorldConfig = Field(default_factory=WorldConfig)
    cameras: list[CameraConfig] = Field(default_factory=lambda: [CameraConfig(id="cam_up")])
    sonar: SonarConfig = Field(default_factory=SonarConfig)
    nav: NavConfig = Field(default_factory=NavConfig)


def format_validation_error(source: str, err: ValidationError) -> str:
    e = err.errors()[0]
    loc = ".".join(str(p) for p in e["loc"]) or "(root)"
    extra = f" (and {len(err.errors()) - 1} more)" if len(err.errors()) > 1 else ""
    return f"{source}: {loc}: {e['msg']}{extra}"


def load_yaml_config(path: str | Path, model: type[_Model], base: dict | None = None) -> _Model:
    """Validate a YAML file against ``model`` (merged over ``base``); errors name the file and field."""
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such file") from None
    except yaml.YAMLError as e:
        raise ConfigError(f"{path}: not valid YAML ({str(e).splitlines()[0]})") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping at the top level")
    merged = deep_merge(base or {}, data)
    try:
        return model.model_validate(merged)
    except ValidationError as e:
        raise ConfigError(format_validation_error(str(path), e)) from None


def parse_assignments(items, source: str = "--param") -> dict:
    """``["key=value", ...]`` -> ``{key: value}``, each value read as a YAML scalar or list (``1.3``,
    ``plane``, ``[1, 2]``, ``true``), so a bare word needs no JSON quotes."""
    out = {}
    for item in items or ():
        key, eq, text = item.partition("=")
        if not eq or not key.strip():
            raise ConfigError(f"{source} {item!r}: expected key=value")
        try:
            out[key.strip()] = yaml.safe_load(text)
        except yaml.YAMLError:
            raise ConfigError(f"{source} {item!r}: value is not valid YAML") from None
    return out


def deep_merge(a: dict, b: dict) -> dict:
    out = dict(a)
    for k, v in b.items():
        out[k] = deep_merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


class AidingConfig(_Model):
    depth: bool = Field(True, description="absolute z from nav/depth.csv (pressure sensor)")
    depth_sigma: float = Field(0.05, gt=0, description="m")
    heading: bool = Field(False, description="absolute yaw from nav/heading.csv (off: polar compasses are biased)")
    heading_sigma_deg: float = Field(5.0, gt=0)
    altitude: bool = Field(False, description="change of z between nodes from nav/altitude.csv (ice assumed level)")
    altitude_sigma: float = Field(0.05, gt=0, description="m between two altitude factors: how far the ice draft may change")
    level: bool = Field(True, description="roll and pitch near zero: an underwater vehicle is passively stable in "
                                          "both; keeps the graph well-posed when only odometry constrains them")
    level_sigma_deg: float = Field(3.0, gt=0, description="deg; passively stable vehicles seldom lean more")
    interval: float = Field(0.2, gt=0, description="s between absolute factors of one kind (the nav rate: "
                                                   "a sample is not counted at every camera node)")
    level_interval: float = Field(0.2, gt=0, description="s between level priors")


class FusionConfig(_Model):
    """Factor-graph fusion (dissertation chapter 8 and section 9.3)."""

    smoother: Literal["batch", "isam2", "fixed-lag"] = Field("batch", description="batch (Levenberg-Marquardt) | isam2 | fixed-lag")
    lag: float = Field(10.0, gt=0, description="s, fixed-lag window")
    sigmas_every: int = Field(1, ge=1, description="fixed-lag: marginal sigmas of every n-th node (each costs "
                                                   "~2.5 ms, three quarters of the fixed-lag time: 0.6-0.8 ms a node without; "
                                                   "the others are written as nan)")
    noise: Literal["inliers", "covariance"] = Field("covariance", description="covariance (each estimator's own, "
                                                "inlier model where it gives none; measured better on every "
                                                "translating mission) | inliers (eq. 48, Tables 24-25: the "
                                                "dissertation's; better on turns on the spot)")
    t_inliers: int = Field(200, gt=0, description="inlier count of a robust estimate (dissertation: 200)")
    camera_scale: Literal["eq45", "projection"] = Field("eq45", description="unit camera translations get their length from the sonar: "
                                                  "eq45 (dissertation) | projection (least squares)")
    camera_metric: Literal["own", "sonar"] = Field("own", description="metric camera translations (the plane model): "
                                                   "own (their length as the camera measured it) | sonar (their "
                                                   "direction only, the length from the sonar as for unit ones, where "
                                                   "the sonar measured the step; own where it did not)")
    robust: Literal["none", "huber", "cauchy"] = Field("none", description="none | huber | cauchy on odometry factors")
    robust_k: float = Field(1.345, gt=0)
    loops: bool = Field(True, description="use the run's sonar loop closures (loops/<sonar>.csv, `icenav loops`) "
                                          "where there are some; batch and isam2 smoothers")
    loop_calibration: bool = Field(True, description="covariance mode, batch and isam2 over a whole dive: each "
                                   "valid loop judges both sensors' yaw claims over its span (a sensor whose own "
                                   "chain misses the loop's yaw by more than its claimed sd has its yaw variances "
                                   "there scaled until the miss is one sigma; icenav.fusion.loops.loop_calibration)")
    loop_robust: Literal["none", "huber", "cauchy"] = Field("huber", description="robust kernel on loop-closure "
                                                            "factors, whose matches are already gated against the "
                                                            "dead reckoning (icenav.sonar.loops.check_loop).  Cauchy "
                                                            "(k 2-10) left a correct loop at a sixth of its weight "
                                                            "where the odometry's claimed variance hides its bias "
                                                            "(yaw-only multi-year spin: 0.9 deg off after 360 deg "
                                                            "against a 0.2 deg claimed sd): sonar with the loop "
                                                            "0.374 % of rotation, 0.308 with huber or none")
    loop_robust_k: float = Field(2.0, gt=0)
    sonar_correlation: float = Field(0.0, ge=0, le=1, description="share of the sonar's off-diagonal covariance kept "
                                     "(its sway-yaw correlation: a fan cannot tell a yaw from a rotation about its own "
                                     "centre); 0: variances only.  Kept, it turns any disagreement of the camera on sway "
                                     "into a yaw correction: 600 m rectangle fused 0.375/0.258 % with 1, 0.321/0.069 "
                                     "with 0 (sonar alone 0.309/0.076); yaw-only multi-year 0.342 with 1, 0.392 with 0 "
                                     "(benchmarks/fusion_reference.py)")
    camera_gate: float = Field(22.46, ge=0, description="chi-square (6 dof; 22.46 = p 0.999) of the camera's motion "
                                                       "against the sonar (x, y, yaw) and the motion model (z, roll, "
                                                       "pitch) above which a camera pair is dropped; 0: off")
    adaptive: bool = Field(True, description="covariance mode: inflate the camera's covariance by the running mean "
                                             "of its normalised disagreement with the sonar (never deflate)")
    consistency_window: float = Field(5.0, ge=0, description="s; adaptive: the disagreement is also judged summed "
                                                             "over this window, so a camera bias that lasts seconds "
                                                             "(faint ice) inflates it, not only per-step noise; 0: per step only")
    spin_turn: float = Field(20.0, ge=0, description="deg per m; adaptive: a step the sonar says turns more than this "
                                                     "per metre travelled is a turn on the spot, and there the roles "
                                                     "swap: the camera's yaw (a rotation needs no height) judges the "
                                                     "sonar's, which carries the relief under its tilted fan, and the "
                                                     "sonar's yaw variance is inflated by the running mean of its "
                                                     "normalised disagreement (the camera's inflation is not learnt "
                                                     "there); 0: the sonar judges on every step")
    spin_rotation_only: bool = Field(True, description="on a turn on the spot (spin_turn), a camera motion whose "
                                                       "translation fails camera_gate but whose rotation passes it "
                                                       "is kept for its rotation alone")
    camera_bias_window: float = Field(300.0, ge=0, description="s; covariance mode: three camera biases are fitted "
                                                               "against the sonar over about this long (exponential "
                                                               "forgetting) on robust pairs (t_inliers), "
                                                               "variance-weighted and clipped at 3 sigma, and taken "
                                                               "off each camera step after the gate: "
                                                               "its heading drift per metre (straight steps only; "
                                                               "lamp-lit relief drifts it, benchmarks/"
                                                               "camera_glide_bias.py), its metric step scale (the "
                                                               "plane scale runs 0.96-1.01 by ice type) and its "
                                                               "sideways slip per metre (the mounting's yaw).  Fused "
                                                               "max accumulated x / y %, off -> on: s-curve 0.114 / "
                                                               "0.112 -> 0.104 / 0.105, with dropouts 0.104 / 0.148 -> "
                                                               "0.097 / 0.094, rectangle 0.294 / 0.177 -> 0.249 / "
                                                               "0.055, surge 0.102 / 0.423 -> 0.097 / 0.373; 0: off")
    max_wait: float = Field(2.0, gt=0, description="s the camera may run ahead of a silent sonar before "
                                                   "its nodes are committed without sonar")
    gap: float = Field(0.5, gt=0, description="s without camera frames after which nodes come from sonar stamps")
    hold_velocity_sigma: float = Field(0.1, gt=0, description="m/s: a rejected sonar pair is bridged by the "
                                                              "last robust velocity with this uncertainty")
    hold_yaw_rate_sigma_deg: float = Field(1.0, gt=0, description="deg/s, same for yaw")
    gap_model: Literal["smooth", "hold"] = Field("smooth", description="covariance mode, a step no valid sonar pair "
                                                 "covers: smooth (its body twist continues the step before's as a "
                                                 "random walk, so a gap is bridged from both its ends) | hold (the "
                                                 "last robust sonar velocity, as the inliers mode always does)")
    gap_velocity_walk: float = Field(0.02, gt=0, description="m/s per sqrt(s): smooth gaps, how fast the "
                                                              "velocity may wander (the rectangle's corners: 0.025)")
    gap_yaw_rate_walk_deg: float = Field(0.1, gt=0, description="deg/s per sqrt(s), same for the yaw rate "
                                                                "(the s-curve: 0.12)")
    attitude_walk_deg: float = Field(2.0, gt=0, description="deg/sqrt(s): keeps roll and pitch posed where no "
                                                            "camera measured them")
    heave_walk: float = Field(0.1, gt=0, description="m/sqrt(s), same for z")
    aiding: AidingConfig = Field(default_factory=AidingConfig)



class MappingConfig(_Model):
    """Texture and anomaly mapping (dissertation chapter 6; constants of Table 13 as defaults)."""

    # --- features (Shi-Tomasi + SIFT standing in for SURF) on the CLAHE image odometry uses --------
    clahe_clip: float = Field(2.0, gt=0)
    clahe_tiles: int = Field(8, ge=1)
    max_features: int = Field(1000, ge=1, description="per detector, strongest first")
    gftt_blur: float = Field(1.5, ge=0, description="px, Gaussian sigma before Shi-Tomasi (pixel noise is not texture)")
    gftt_min_eigen: float = Field(2e-4, gt=0, description="absolute minimum-eigenvalue threshold of a Shi-Tomasi corner "
                                                          "(OpenCV's qualityLevel is relative to the frame's strongest "
                                                          "corner, which makes smooth ice look textured)")
    gftt_min_distance: int = Field(7, ge=1, description="px")
    sift_contrast: float = Field(0.03, gt=0, description="SIFT contrastThreshold")
    sift_scale: int = Field(2, ge=1, description="SIFT runs on the frame downscaled by this (4x faster at 2; the blobs "
                                                 "that make texture are not the finest)")
    fused_scale: int = Field(2, ge=1, description="the fused detector's cues run on the frame downscaled by this; its "
                                                  "pixel parameters below are at full resolution")
    # --- Table 13 -------------------------------------------------------------------------------
    cover_radius: int = Field(20, ge=1, description="r, px: coverage circle of each feature (texture)")
    n_cluster: int = Field(20, ge=1, description="N_cluster: k-means k = n / N_cluster (eq. 24)")
    box: int = Field(30, ge=1, description="S, px: side of the box around each cluster mean")
    t_cluster: float = Field(0.8, gt=0, le=1, description="T_cluster: share of a cluster's points inside its box")
    cluster_min_points: int = Field(5, ge=1, description="smallest cluster that can be an anomaly (ours: a cluster "
                                                         "of one point is trivially dense)")
    blue_low: int = Field(82, ge=0, le=179, description="T_BL, OpenCV hue 0-179")
    blue_high: int = Field(151, ge=0, le=179, description="T_BH")
    hist_low: float = Field(0.0001, ge=0, le=1, description="T_HL: hue bins with fewer pixels (share) are noise")
    hist_high: float = Field(0.1, ge=0, le=1, description="T_HH: hue bins with more pixels (share) are background")
    min_area_pct: float = Field(0.03, gt=0, description="T_A, % of the image: smallest anomaly component")
    morphology: int = Field(4, ge=0, description="dilations then erosions of the hue masks (Figures 67-68)")
    # --- fused detector (our addition; sections 6.3.4 and 9.3) ---------------------------------------
    colour_k: float = Field(6.0, gt=0, description="fused: colour anomaly threshold in robust sigmas of the chroma "
                                                   "across the frame's ice hue")
    colour_blur: float = Field(1.5, ge=0, description="px, Gaussian sigma before the colour cue")
    contrast_k: float = Field(6.0, gt=0, description="fused: brightness anomaly threshold in robust local sigmas")
    contrast_scale: float = Field(12.0, gt=0, description="px, sigma of the background the brightness is compared with")
    noise_window: int = Field(41, ge=3, description="px, window of the local brightness noise")
    noise_clip: float = Field(3.0, gt=1, description="cap, in frame medians, of a pixel's share of the local noise")
    edge_px: int = Field(4, ge=0, description="px at the frame edge the brightness cue ignores")
    edge_blob_min_area_px: int = Field(100, ge=1, description="px: smallest blob cut by the frame edge")
    blob_max_px: int = Field(60, ge=1, description="px: a bright/dark component no longer than this is a blob")
    line_elongation: float = Field(8.0, gt=1, description="principal-axis ratio from which a component is a line (crack)")
    ring_max_px: int = Field(480, ge=1, description="px: largest closed outline taken for a deformation's rim")
    flat_scale: int = Field(8, ge=1, description="downscaling of the frames the lamp pattern is learnt on")
    flat_frames: int = Field(100, ge=2, description="frames the lamp pattern averages over")
    region_k: float = Field(3.5, gt=0, description="large-scale brightness threshold, robust sigmas of the flattened frame")
    region_min: float = Field(0.15, ge=0, description="and at least this ratio to the lamp pattern")
    region_min_area_pct: float = Field(1.0, gt=0, description="% of the frame a brightness region must cover")
    relief_window: float = Field(60.0, gt=0, description="s, centred window over which the fused detector judges "
                                                         "whether the ice's own topography is all edges")
    relief_share: float = Field(0.4, gt=0, le=1, description="share of frames with edges above which edges are the "
                                                             "ice, not anomalies (multi-year cell walls)")
    contrast_min_area_px: int = Field(25, ge=1, description="fused: smallest bright/dark blob (small animals are "
                                                            "below T_A)")
    texture_smooth: float = Field(10.0, ge=0, le=100, description="% point cover below which the ice counts as smooth: "
                                                                 "feature clusters trusted")
    # --- ice classes (Table 15), chosen on the surge-all-up mission (benchmarks/mapping_reference.py --calibrate;
    # 2026-12-18, its camera at 2 Hz: 97.96 % of 2400 frames consistent, 99.9 % away from ice-type boundaries;
    # smooth 10-25 x rough 50-65 all within 97.2-98.0 %), not on the rectangle they are scored on ---------------
    smooth_cover_max: float = Field(15.0, gt=0, le=100, description="% point cover below which the ice is smooth: "
                                                                     "first-year, or multi-year by its relief")
    rough_cover_min: float = Field(55.0, gt=0, le=100, description="% point cover from which the ice is rough: "
                                                                     "platelet or frazil; between smooth_cover_max and "
                                                                     "this, multi-year ice's cells")
    smooth_multiyear_relief: float = Field(0.04, gt=0, description="robust spread of a smooth frame's brightness over "
                                                                   "the lamp pattern above which it is multi-year")
    multiyear_relief: float = Field(0.022, gt=0, description="median of that spread around a frame above which its "
                                                              "relief edges are the ice's (domes 0.45 m high)")
    boundary_run: float = Field(6.0, ge=0, description="s: a shorter run of multi-year frames between two other "
                                                         "classes is a crossing from smooth to rough ice, settled "
                                                         "to its neighbours (0: off; at most relief_window / 2)")
    frazil_features: int = Field(1800, ge=1, description="features per frame from which rough ice is frazil (point "
                                                         "cover saturates on platelet and frazil alike; the count does not)")
    # --- georeferencing and merging ----------------------------------------------------------------
    merge_distance: float = Field(0.3, ge=0, description="m: detections nearer than this (plus their extents) on the "
                                                         "ice are one mapped anomaly")
    max_anomaly_radius: float = Field(1.5, gt=0, description="m: a mapped anomaly grows no larger by merging (the "
                                                             "largest simulated ones, cracks, are 2.5 m long)")
    min_frames: int = Field(1, ge=1, description="frames a mapped anomaly must be seen in")
    thumbnail_px: int = Field(96, ge=16)
    top_frames: int = Field(50, ge=1, description="length of the frames-of-interest list")

    @field_validator("blue_high")
    @classmethod
    def _band(cls, v, info):
        lo = info.data.get("blue_low", 0)
        if v <= lo:
            raise ValueError(f"must be above blue_low ({lo})")
        return v

    @field_validator("boundary_run")
    @classmethod
    def _run_in_window(cls, v, info):
        w = info.data.get("relief_window", 0)
        if v > w / 2:
            raise ValueError(f"must be at most relief_window / 2 ({w / 2:g} s): the frames around are only kept that long")
        return v

    @field_validator("rough_cover_min")
    @classmethod
    def _cover_bands(cls, v, info):
        lo = info.data.get("smooth_cover_max", 0)
        if v < lo:
            raise ValueError(f"must not be below smooth_cover_max ({lo})")
        return v


class SonarOdometryConfig(_Model):
    method: Literal["lk-rigid", "farneback", "ecc", "phase-correlation"] = Field(
        "lk-rigid", description="sonar motion estimator (chapter 7; phase-correlation: Hurtos et al. 2015)")
    sensor: str | None = Field(None, description="sonar id (default: the dataset's first)")
    max_rate: Annotated[float, Field(ge=0)] | Literal["auto"] = Field(
        "auto", description="Hz: frame pairs are taken at most this often, each frame at least 0.95 / max_rate s after "
                            "the last one taken (the estimators are tuned on 0.25 m steps; 5 cm steps, a 10 Hz sonar at "
                            "0.5 m/s or a 2 Hz one at 0.1 m/s, read a surge 0.6-0.8 % short); auto: the rate at which the "
                            "dive's median pair (24 sampled) moves 0.2 m or turns 0.8 deg, at least 0.5 Hz; 0: every "
                            "frame")
    range_blur_sigma: float = Field(1.3, ge=0, description="px, Gaussian sigma along range before tracking (0.5 across "
                                                           "beams): range speckle is critically sampled and lighter blur "
                                                           "misreads sub-bin range motion, which the fit turns into yaw")
    range_profile: bool | None = Field(None, description="divide each range row by its mean over the beams before "
                                                         "tracking (the sensor-fixed range envelope held tracks back; "
                                                         "yaw-only platelet 0.204 -> 0.071 % of rotation); default: "
                                                         "the method's (on, off for ecc)")

    relief_sigma: float | None = Field(None, ge=0, description="m, spread of the ice's relief about the plane at the "
                                                               "altitude, carried into each track's error ellipse by "
                                                               "the tracking methods' fit (0: flat ice; default: the "
                                                               "method's, 0.15: s-curve x / y / yaw 0.169 / 0.259 / "
                                                               "0.133 -> 0.092 / 0.114 / 0.100 % of distance)")

    jackknife_blocks: tuple[int, int] | None = Field(
        None, description="(range bands, beam sectors): each pair's covariance is at least the delete-one-block "
                          "jackknife's, as tracks in one region of the fan share errors (yaw-only multi-year yaw "
                          "NEES 8.5 -> 2.5, fused 0.292 -> 0.227 % of rotation); fewer than 3 blocks: off; default: "
                          "the method's, (2, 4)")
    ice_slope_sigma: float | None = Field(
        None, ge=0, description="prior sd of the ice's slope across the fan, fitted with each pair that turns less "
                                "than 1 deg per m (a sloping patch read as yaw on straight legs: surge y 0.378 -> "
                                "0.289 %, rectangle x 0.280 -> 0.262 %); 0: off; default: the method's, 0.03")

    upsample_refine: int | None = Field(
        None, ge=1, le=8, description="lk-rigid: > 1 refines each track on frames upsampled this many times across "
                                      "the beams (OpenCV's bilinear LK reads a turn 0.3 % short or 0.2 % long "
                                      "depending on the turn per frame; 2 removes that: yaw-only first-year 0.107 "
                                      "-> 0.061 %, but frazil 0.040 -> 0.073, surge y 0.289 -> 0.334); default 1")

    edge_min_turn: float | None = Field(
        None, ge=0, description="lk-rigid: pairs turning more than this many deg per m travelled are fitted at the ice "
                                "height the fan's near edge shows, not the altimeter's spot above (an anomaly "
                                "there made turns on the spot read 0.25-2 % short); 0: never; default 20")

    @model_validator(mode="after")
    def _options_fit_their_method(self):
        for name in ("relief_sigma", "jackknife_blocks", "ice_slope_sigma"):
            if getattr(self, name) is not None and self.method == "phase-correlation":
                raise ValueError(f"{name}: phase-correlation fits no tracks (lk-rigid, farneback and ecc do)")
        for name in ("upsample_refine", "edge_min_turn"):
            if getattr(self, name) is not None and self.method != "lk-rigid":
                raise ValueError(f"{name}: an option of lk-rigid only")
        if self.jackknife_blocks is not None and min(self.jackknife_blocks) < 0:
            raise ValueError("jackknife_blocks: counts of range bands and beam sectors, not negative")
        return self

    def params(self) -> dict:
        """The estimator parameters this config sets."""
        given = {} if self.range_profile is None else {"range_profile": self.range_profile}
        for name in ("relief_sigma", "jackknife_blocks", "ice_slope_sigma", "upsample_refine", "edge_min_turn"):
            if getattr(self, name) is not None:
                given[name] = getattr(self, name)
        return {"range_blur_sigma": self.range_blur_sigma, **given}


class CameraOdometryConfig(_Model):
    method: Literal["auto", "homography", "essential"] = Field(
        "homography", description="camera motion model (chapter 5).  homography: the ice plane and the altitude give "
                                  "metric motion (a run always has an altitude); on the 377 m all-ice s-curve it fused to "
                                  "x 0.84 % / yaw 0.25 % where auto, which falls back to the essential matrix (degenerate "
                                  "over a plane), gave 1.81 % / 0.55 %")
    sensor: str | None = Field(None, description="camera id (default: the first up-looking camera, else the first)")
    keyframe_max: int = Field(10, ge=0, description="frames a keyframe's features are tracked and fitted against "
                                                    "(0: every pair frame to frame, as chapter 5)")
    image_scale: float = Field(1.0, gt=0.1, le=1.0, description="track on frames resized by this factor (0.5: twice "
                                                               "as fast, fewer valid pairs on faint ice)")
    refine: Literal["ecc", "none"] = Field("ecc", description="metric models: refine each fit by aligning the whole "
                                                              "frames (ECC); sparse tracks under-turn 5 % on faint "
                                                              "first-year ice.  none: sparse only, ~30 ms/frame faster")
    parallax_refit: bool = Field(True, description="after ECC, refit a turn's rotation to the epipolar constraint on "
                                                   "the residual flow, which holds over relief (a camera on a lever arm "
                                                   "translates as the vehicle turns: up camera alone, 360 deg yaw-only "
                                                   "multi-year seeds 0 / 1 / 2 0.182 / 0.348 / 0.150 -> 0.054 / 0.035 / "
                                                   "0.043 % of rotation)")

    faint: Literal["dense", "none"] = Field("none", description="dense: estimate the pairs the sparse fit rejects on "
                                                                "faint ice by aligning the whole frames against the "
                                                                "learnt light pattern (x, y, yaw; first-year pairs valid "
                                                                "while translating 37 -> 94 % on the s-curve, fused "
                                                                "unchanged there but the demo's fused drift 0.08 -> 0.16 %)")
    faint_model: Literal["euclidean", "translation"] = Field("euclidean", description="faint-ice alignment: x, y and "
                                                                                      "yaw, or x and y only")
    rotation_model: Literal["auto", "on", "off"] = Field(
        "auto", description="fit a pair as a turn on the spot where its tracks show no translation (GRIC, 3 against "
                            "8 parameters).  auto: for a camera looking less than 45 deg up (a forward camera: its far "
                            "ice lets the plane trade yaw for sway), not for an up camera")
    sway_heave_rate: float | None = Field(
        None, ge=0, description="m/s: prior on the vehicle's sideways and vertical speed (sway, heave) in the plane "
                                "fit (0: none).  None (auto): 0.02 for a camera looking less than 45 deg up (forward "
                                "s-curve camera alone: yaw 12.9 -> 6.7 % of rotation, metric x / y 44 / 34 -> 13 / 11 %), "
                                "none for an up camera")
    track_whitening: bool | None = Field(
        False, description="weigh each track's two directions in the plane fit by the texture around it (the "
                           "aperture problem: a stripe informs only across it).  Forward camera alone, 30 m platelet "
                           "surge x / y % 7.40 / 22.2 -> 6.20 / 18.8, but 360 deg yaw-only platelet 0.248 -> 0.318 and "
                           "first-year 8.59 -> 12.7 % of rotation; fused s-curve unchanged (CameraOdometryParams).  "
                           "None: on for a camera looking less than 45 deg up")

    def params(self) -> dict:
        """The ``CameraOdometryParams`` this config sets."""
        return {"keyframe_max": self.keyframe_max, "image_scale": self.image_scale, "refine": self.refine,
                "faint": self.faint, "faint_model": self.faint_model, "rotation_model": self.rotation_model,
                "parallax_refit": self.parallax_refit, "sway_heave_rate": self.sway_heave_rate,
                "track_whitening": self.track_whitening}


def _streaming_fusion() -> "FusionConfig":
    return FusionConfig(smoother="fixed-lag")


class RunConfig(_Model):
    """``icenav run``: one pass over a dive.  ``icenav config dump`` prints these defaults."""

    sonar: SonarOdometryConfig = Field(default_factory=SonarOdometryConfig)
    camera: CameraOdometryConfig = Field(default_factory=CameraOdometryConfig)
    fusion: FusionConfig = Field(default_factory=_streaming_fusion,
                                 description="fixed-lag streams final poses (bounded memory); batch and isam2 "
                                             "give their poses at the end, so mapping georeferences then")
    mapping: MappingConfig = Field(default_factory=MappingConfig)
    map: bool = Field(True, description="texture and anomaly mapping on the odometry camera's frames")
    map_every: Annotated[int, Field(ge=1)] | Literal["auto"] = Field("auto", description="map every n-th camera frame (odometry still uses "
                                                                 "them all); auto: about map_rate frames per second")
    map_rate: float = Field(2.5, gt=0, description="Hz of mapped frames when map_every is auto: at 0.5 m/s and 2.5 m "
                                                   "under the ice 20 cm apart, so consecutive mapped frames still "
                                                   "overlap by ~90 % (at 10 Hz every frame overlaps the last by 98 %)")
    altitude: float | None = Field(None, gt=0, description="m to the ice when the dataset has no nav/altitude.csv")
    altitude_source: Literal["auto", "nav", "sonar", "fixed"] = Field(
        "auto", description="where the altitude to the ice comes from: nav (nav/altitude.csv), fixed (altitude), sonar "
                            "(the sonar's near edge of the ice, frame by frame: icenav.sonar.altitude), or auto: nav "
                            "when the dataset has it, else altitude when given, else the sonar")
    checkpoint_every: float = Field(20.0, gt=0, description="s of mission time between checkpoints (--resume)")
    parallel: bool = Field(True, description="each sensor stream's per-frame work on its own thread, ahead of the "
                                             "main loop (same results as serial)")

    def map_every_frames(self, camera_rate: float) -> int:
        """``map_every`` in frames of a camera running at ``camera_rate`` Hz."""
        if self.map_every != "auto":
            return int(self.map_every)
        ok = camera_rate > 0 and camera_rate < float("inf")
        return max(1, int(round(camera_rate / self.map_rate))) if ok else 1
