"""The ``icenav`` command line: thin, imports lazily, turns known errors into one line and status 2."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

app = typer.Typer(add_completion=False, no_args_is_help=True, pretty_exceptions_enable=False,
                  help="Navigation and mapping beneath sea ice from an underwater vehicle's sonar and camera.")


def _fail(msg: str) -> None:
    typer.echo(f"icenav: error: {msg}", err=True)
    raise typer.Exit(2)


def _with_progress(label: str, run):
    """``run(progress_callback)`` under a progress bar; known errors become one line and status 2."""
    from .core.errors import IcenavError

    try:
        prog, cb = _progress(label)
        try:
            return run(cb)
        finally:
            if prog.live.is_started:
                prog.stop()
    except IcenavError as e:
        _fail(str(e))


def _progress(label: str):
    """A rich progress bar on stderr (frames done, frames/s, time left, and a status text when the
    caller gives one) as a callback(done, total[, status])."""
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TaskProgressColumn, TextColumn, TimeRemainingColumn

    prog = Progress(TextColumn(label), BarColumn(), MofNCompleteColumn(), TaskProgressColumn(),
                    TextColumn("{task.fields[fps]} frames/s"), TimeRemainingColumn(), TextColumn("{task.fields[status]}"),
                    console=Console(stderr=True))
    task = prog.add_task(label, total=None, fps="-", status="")

    def cb(done: int, total: int, status: str = "") -> None:
        if not prog.live.is_started:
            prog.start()
        speed = prog.tasks[0].speed
        prog.update(task, completed=done, total=total, fps=f"{speed:.1f}" if speed else "-", status=status)
        if done >= total:
            prog.stop()

    return prog, cb


@app.command()
def simulate(
    scenario: Optional[str] = typer.Argument(None, help="{trajectory}-{ice}-{camera}, e.g. surge-all-up; or 'calibration'"),
    out: Optional[Path] = typer.Option(None, "--out", "-o", help="dataset folder to write"),
    list_: bool = typer.Option(False, "--list", help="list the named scenarios and exit"),
    distance: Optional[float] = typer.Option(None, help="m, translation trajectories"),
    angle: Optional[float] = typer.Option(None, help="deg, yaw-only"),
    speed: Optional[float] = typer.Option(None, help="m/s"),
    altitude: Optional[float] = typer.Option(None, help="m below the ice"),
    seed: Optional[int] = typer.Option(None, help="random seed (same seed, same bytes)"),
    camera_rate: Optional[float] = typer.Option(None, help="Hz"),
    sonar_rate: Optional[float] = typer.Option(None, help="Hz"),
    no_sonar: bool = typer.Option(False, "--no-sonar", help="cameras only"),
    sensor: list[str] = typer.Option([], "--sensor", help="render only this sensor (repeatable; the world, anomalies "
                                     "included, stays the whole mission's, so its frames are the same bytes)"),
    event: list[str] = typer.Option([], help="KIND:START:DURATION[:MODE], e.g. ice-out-of-view:20:30:descend (s)"),
    config: Optional[Path] = typer.Option(None, help="YAML file of SimulationConfig fields, merged over the scenario"),
    views: int = typer.Option(20, help="calibration: number of chessboard views"),
    camera: str = typer.Option("up", help="calibration: up | fwd"),
    lens: str = typer.Option("radtan", help="calibration: radtan | fisheye (dome port)"),
    force: bool = typer.Option(False, "--force", help="replace an existing output folder"),
    reuse: bool = typer.Option(False, "--reuse", help="keep an existing output folder if it is what this command "
                               "would simulate now (same config, simulator code and library versions: "
                               "truth/provenance.yaml), else replace it, saying why"),
    dump_config: bool = typer.Option(False, "--dump-config", help="print the resolved configuration and exit"),
    workers: Optional[int] = typer.Option(None, min=1, help="rendering processes (default: one per core for missions of 400+ frames)"),
) -> None:
    """Simulate an under-ice mission (camera + forward-looking sonar + nav, with exact truth)."""
    from .core.errors import IcenavError

    try:
        from .sim import scenarios

        if list_:
            ref = set(scenarios.REFERENCE)
            for name in scenarios.all_names():
                typer.echo(f"{name}{'  (reference)' if name in ref else ''}")
            return
        if scenario is None:
            _fail("give a scenario name (icenav simulate --list) or 'calibration'")
        if scenario == "calibration":
            return _simulate_calibration(out, views, camera, seed or 0, force, lens)
        cfg = scenarios.scenario(scenario)
        if config is not None:
            from .config import SimulationConfig, load_yaml_config

            cfg = load_yaml_config(config, SimulationConfig, cfg.model_dump())
        _apply_overrides(cfg, distance, angle, speed, altitude, seed, camera_rate, sonar_rate, no_sonar, event)
        if dump_config:
            import yaml

            typer.echo(yaml.safe_dump(cfg.model_dump(mode="json"), sort_keys=False))
            return
        if out is None:
            _fail("give --out DATASET_FOLDER")
        from .sim.mission import simulate as run

        if reuse:
            from .sim.provenance import out_of_date

            why = out_of_date(out, cfg, sensor or None)
            if why is None:
                typer.echo(f"kept {out} (what this command would simulate now)")
                return
            if why != "no dataset":
                typer.echo(f"re-simulating {out}: {why}")
            force = True
        prog, cb = _progress(f"simulating {cfg.name}")
        try:
            path = run(cfg, out, overwrite=force, progress=cb, workers=workers, sensors=sensor or None)
        finally:
            if prog.live.is_started:
                prog.stop()
        typer.echo(f"wrote {path}")
    except IcenavError as e:
        _fail(str(e))


def _apply_overrides(cfg, distance, angle, speed, altitude, seed, camera_rate, sonar_rate, no_sonar, events) -> None:
    from pydantic import ValidationError

    from .config import EventConfig, format_validation_error
    from .core.errors import ConfigError

    try:
        if distance is not None:
            cfg.trajectory.distance = distance
        if angle is not None:
            cfg.trajectory.angle_deg = angle
        if speed is not None:
            cfg.trajectory.speed = speed
        if altitude is not None:
            cfg.trajectory.altitude = altitude
        if seed is not None:
            cfg.seed = seed
        if camera_rate is not None:
            for c in cfg.cameras:
                c.rate = camera_rate
        if sonar_rate is not None:
            cfg.sonar.rate = sonar_rate
        if no_sonar:
            cfg.sonar.enabled = False
        for spec in events:
            parts = spec.split(":")
            if len(parts) not in (3, 4):
                raise ConfigError(f"--event {spec!r}: expected KIND:START:DURATION[:MODE]")
            try:
                start, dur = float(parts[1]), float(parts[2])
            except ValueError:
                raise ConfigError(f"--event {spec!r}: START and DURATION must be numbers (s)") from None
            ev = EventConfig(kind=parts[0], start=start, duration=dur, mode=parts[3] if len(parts) == 4 else "descend")
            cfg.trajectory.events = [*cfg.trajectory.events, ev]
    except ValidationError as e:
        raise ConfigError(format_validation_error("argument", e)) from None
    # semantic checks that pydantic cannot do field by field
    from .sim.trajectories import EVENT_KINDS

    for e in cfg.trajectory.events:
        if e.kind not in EVENT_KINDS:
            raise ConfigError(f"event kind {e.kind!r}: expected one of {', '.join(EVENT_KINDS)}")


def _simulate_calibration(out: Optional[Path], views: int, camera: str, seed: int, force: bool, lens: str = "radtan") -> None:
    from .sim.calibration import write_calibration_set

    if out is None:
        _fail("give --out FOLDER for the chessboard views")
    path = write_calibration_set(out, camera=camera, views=views, seed=seed, overwrite=force, lens=lens)
    typer.echo(f"wrote {path}")


@app.command()
def info(dataset: Path = typer.Argument(..., help="dataset folder")) -> None:
    """Print what a dataset holds: sensors, frame counts, rates, duration, truth."""
    from .core.errors import IcenavError

    try:
        from .io.dataset import Dataset

        s = Dataset(dataset).summary()
    except IcenavError as e:
        _fail(str(e))
    from rich.console import Console
    from rich.table import Table

    con = Console()
    con.print(f"[bold]{s['name']}[/bold]  {s['path']}  duration {s['duration']:.2f} s")
    t = Table("sensor", "type", "frames", "rate (Hz)", "size", "start (s)", "duration (s)")
    for x in s["sensors"]:
        t.add_row(x["id"], x["type"], str(x["frames"]), f"{x['rate_hz']:.3f}", x["size"],
                  f"{x['start']:.3f}" if x["start"] is not None else "-", f"{x['duration']:.2f}")
    con.print(t)
    if s["nav"]:
        con.print("nav: " + ", ".join(f"{k} ({v['samples']} samples, {v['rate_hz']} Hz)" for k, v in s["nav"].items()))
    else:
        con.print("nav: none")
    if s["truth"]:
        con.print("truth: " + ", ".join(f"{k} {v}" for k, v in s["truth"].items()))
    else:
        con.print("truth: none")
    from .sim.provenance import describe

    made = describe(dataset)
    if made:
        con.print(f"simulated: {made}")


@app.command()
def preview(
    dataset: Path = typer.Argument(..., help="dataset folder"),
    out: Optional[Path] = typer.Option(None, "--out", "-o", help="PNG to write (default DATASET/preview.png)"),
    frames: int = typer.Option(5, help="frames per sensor in the strip"),
) -> None:
    """One PNG: the truth map (ice regions, anomalies, trajectory) and a strip of camera and sonar frames."""
    from .core.errors import IcenavError

    try:
        from .preview import write_preview

        path = write_preview(dataset, out, frames)
    except IcenavError as e:
        _fail(str(e))
    typer.echo(f"wrote {path}")


@app.command()
def demo(out: Path = typer.Option(Path("demo-output"), "--out", "-o", help="folder for the demo's dataset and run"),
         distance: float = typer.Option(30.0, help="m of the all-ice s-curve to simulate")) -> None:
    """Simulate a short all-ice s-curve mission (up- and forward-looking cameras + sonar, exact truth),
    run it (sonar and camera odometry, streaming fusion, mapping), evaluate it against the truth and
    write the report."""
    import time

    from .core.errors import IcenavError
    from .evaluate_run import evaluate_run, trajectory_line
    from .preview import write_preview
    from .report_run import write_report
    from .sim.mission import simulate as sim
    from .sim.scenarios import scenario as get
    from .streaming import run_dive

    try:
        cfg = get("scurve-all-both")
        cfg.trajectory.distance = distance
        out.mkdir(parents=True, exist_ok=True)
        t0 = time.time()
        prog, cb = _progress("simulating scurve-all-both")
        try:
            ds = sim(cfg, out / "dataset", overwrite=True, progress=cb)
        finally:
            if prog.live.is_started:
                prog.stop()
        write_preview(ds, out / "preview.png")
        typer.echo(f"dataset: {ds} ({time.time() - t0:.0f} s; preview {out / 'preview.png'})")
        t1 = time.time()
        run = out / "run"
        if run.exists():
            import shutil

            shutil.rmtree(run)
        res = _with_progress("run", lambda cb: run_dive(ds, run, progress=cb))
        typer.echo(f"run: {run} ({res['frames']} frames in {res['wall_s']:.0f} s, {res['real_time_factor']:.1f}x real time)")
        m = evaluate_run(run, ds)
        for name, t in m["trajectories"].items():
            typer.echo("  " + trajectory_line(name, t))
        sc = m.get("mapping") or {}
        f = sc.get("detectors", {}).get("fused")
        if f:
            typer.echo(f"  mapping: {f['found']}/{sc['anomalies_visible']} truth anomalies found, false frames "
                       f"{f['false_frames_pct']:.1f} %")
        rep = write_report(run, ds)
        typer.echo(f"report: {rep.resolve()}  (run {time.time() - t1:.0f} s, total {time.time() - t0:.0f} s)")
    except IcenavError as e:
        _fail(str(e))


@app.command()
def calibrate(
    images: list[Path] = typer.Argument(..., help="chessboard images, or a folder of them"),
    pattern: str = typer.Option("9x6", help="inner corners COLSxROWS"),
    square: float = typer.Option(0.025, help="square side, m"),
    model: str = typer.Option("radtan", help="radtan (pinhole, k1 k2 p1 p2 k3) | fisheye (dome ports)"),
    out: Path = typer.Option(Path("calibration.yaml"), "--out", "-o", help="calibration.yaml to write"),
    figure: Optional[Path] = typer.Option(None, help="PNG of per-view errors and intrinsics (default beside --out)"),
) -> None:
    """Chessboard calibration: intrinsics, distortion, per-view and mean reprojection error."""
    from .core.errors import ConfigError, IcenavError

    try:
        from .camera.calibration import calibrate as run, calibration_figure
        from .io.files import read_image, write_yaml
        from .io.frames import IMAGE_SUFFIXES

        try:
            cols, rows = (int(v) for v in pattern.lower().split("x"))
        except ValueError:
            raise ConfigError(f"--pattern {pattern!r}: expected COLSxROWS, e.g. 9x6") from None
        files = []
        for p in images:
            files += sorted(q for q in p.iterdir() if q.suffix.lower() in IMAGE_SUFFIXES) \
                if p.is_dir() else [p]
        if not files:
            raise ConfigError(f"no images in {', '.join(str(p) for p in images)}")
        res = run([(f.name, read_image(f)) for f in files], (cols, rows), square, model)
        write_yaml(out, res.to_dict())
        fig = figure or out.with_suffix(".png")
        calibration_figure(res, fig)
    except IcenavError as e:
        _fail(str(e))
    K = res.intrinsics
    used = sum(v.used for v in res.views)
    typer.echo(f"{used} of {len(res.views)} views used; fx {K.fx:.2f} fy {K.fy:.2f} cx {K.cx:.2f} cy {K.cy:.2f} "
               f"({K.model}); rms {res.rms_px:.3f} px, mean {res.mean_error_px:.3f} px; wrote {out} and {fig}")


@app.command("import-sonar")
def import_sonar(
    recording: Path = typer.Argument(..., help="ARIS (.aris) recording or Oculus raw pings"),
    out: Path = typer.Option(..., "--out", "-o", help="dataset folder to write"),
    rate: float = typer.Option(10.0, help="Hz, for Oculus pings (their ping time has no documented unit)"),
    altitude: Optional[float] = typer.Option(None, help="m to the imaged surface, written as nav/altitude.csv"),
    force: bool = typer.Option(False, "--force", help="replace an existing output folder"),
) -> None:
    """Convert a vendor sonar recording into an icenav dataset folder."""
    from .core.errors import IcenavError
    from .io.sonar_files import import_recording, read_sonar_file

    try:
        rec = read_sonar_file(recording, rate=rate)
        path = import_recording(rec, out, overwrite=force, altitude=altitude)
    except IcenavError as e:
        _fail(str(e))
    g = rec.geometry
    typer.echo(f"wrote {path}: {len(rec)} frames, {g.n_beams} beams x {g.n_bins} bins, "
               f"{g.ranges[0]:.2f}-{g.ranges[-1]:.2f} m, bearings {g.extra.get('bearing_table', '')}")


@app.command("import-frames")
def import_frames_cmd(
    source: Path = typer.Argument(..., help="a folder of images (sorted by name) or a video file"),
    calibration: Path = typer.Option(..., "--calibration", "-c", help="calibration.yaml (icenav calibrate)"),
    out: Path = typer.Option(..., "--out", "-o", help="dataset folder to write (the frames stay where they are)"),
    rate: Optional[float] = typer.Option(None, help="Hz (default for a video: its own frame rate)"),
    timestamps: Optional[Path] = typer.Option(None, help="CSV with a 't' column (s), or one stamp per line"),
    start: float = typer.Option(0.0, help="s, the first frame's stamp with --rate"),
    camera_id: str = typer.Option("cam_up", "--id", help="sensor id in the dataset"),
    mount: str = typer.Option("up", help="up | fwd, when the calibration has no T_body_sensor"),
    tilt: Optional[float] = typer.Option(None, help="deg, camera tilt (90 = up-looking, 0 = forward)"),
    altitude: Optional[float] = typer.Option(None, help="m to the ice, written as nav/altitude.csv"),
    force: bool = typer.Option(False, "--force", help="replace an existing output folder"),
) -> None:
    """Make a dataset of an image folder or a video (with timestamps or a frame rate), for icenav run."""
    from .core.errors import IcenavError
    from .io.import_frames import import_frames

    try:
        path = import_frames(source, out, calibration, camera_id, mount, tilt, rate, timestamps, start, altitude, force)
        from .io.dataset import Dataset

        s = Dataset(path, check_images=False).sensors[camera_id]
    except IcenavError as e:
        _fail(str(e))
    typer.echo(f"wrote {path}: {len(s)} frames of {s.width}x{s.height} from {source} ({s.rate:.2f} Hz)")


@app.command("import-bag")
def import_bag_cmd(
    bag: Path = typer.Argument(..., help="ROS 1 .bag or ROS 2 bag folder / .mcap"),
    out: Path = typer.Option(..., "--out", "-o", help="dataset folder to write"),
    camera_topic: Optional[str] = typer.Option(None, help="sensor_msgs Image/CompressedImage topic (default: the only one)"),
    sonar_topic: Optional[str] = typer.Option(None, help="ProjectedSonarImage / SonarImage topic (default: the only one)"),
    camera_info: Optional[str] = typer.Option(None, help="sensor_msgs/CameraInfo topic (default: the only one)"),
    calibration: Optional[Path] = typer.Option(None, help="calibration.yaml instead of a CameraInfo topic"),
    mount: str = typer.Option("up", help="camera mount: up | fwd"),
    sonar_tilt: float = typer.Option(30.0, help="deg, the sonar's tilt up toward the ice (bags do not carry it)"),
    altitude: Optional[float] = typer.Option(None, help="m to the ice, written as nav/altitude.csv"),
    force: bool = typer.Option(False, "--force", help="replace an existing output folder"),
) -> None:
    """Convert a ROS bag's camera and sonar topics into an icenav dataset folder."""
    from .core.errors import IcenavError
    from .io.rosbag import import_bag

    try:
        path = import_bag(bag, out, camera_topic, sonar_topic, camera_info, calibration, mount, sonar_tilt, altitude, force)
        from .io.dataset import Dataset

        ds = Dataset(path, check_images=False)
    except IcenavError as e:
        _fail(str(e))
    parts = [f"{s.id} {len(s)} frames {s.width}x{s.height} ({s.rate:.2f} Hz)" for s in ds.sensors.values()]
    skipped = ds.meta.get("skipped") or {}
    typer.echo(f"wrote {path}: " + ", ".join(parts) + ("; skipped: " + "; ".join(f"{k} ({v})" for k, v in skipped.items())
                                                       if skipped else ""))


odometry_app = typer.Typer(no_args_is_help=True, help="Frame-to-frame motion from one sensor.")
app.add_typer(odometry_app, name="odometry")


def _altitude_from_option():
    return typer.Option("auto", "--altitude-from",
                        help="where the altitude comes from: auto (nav/altitude.csv, else --altitude, else the sonar) | "
                             "nav | sonar (the near edge of the ice in the sonar's frames) | fixed (--altitude)")


@odometry_app.command("sonar")
def odometry_sonar(
    dataset: Path = typer.Argument(..., help="dataset folder"),
    out: Path = typer.Option(..., "--out", "-o", help="run folder"),
    method: str = typer.Option("lk-rigid", help="lk-rigid | farneback | ecc | phase-correlation"),
    sensor: Optional[str] = typer.Option(None, help="sonar id (default: the first)"),
    altitude: Optional[float] = typer.Option(None, help="m below the ice, when the dataset has no nav/altitude.csv"),
    range_blur: Optional[float] = typer.Option(None, help="px, Gaussian sigma along range before tracking (0.5 across "
                                                          "beams; default: the run config's, `icenav config dump`)"),
    range_profile: Optional[bool] = typer.Option(None, "--range-profile/--no-range-profile",
                                                 help="divide each range row by its mean over the beams (default: on)"),
    relief_sigma: Optional[float] = typer.Option(None, help="m, spread of the ice's relief about the plane at the "
                                                            "altitude, in each track's error ellipse (0: flat ice; "
                                                            "default 0.15; not for phase-correlation)"),
    ice_slope_sigma: Optional[float] = typer.Option(None, help="prior sd of the ice's slope across the fan, fitted "
                                                               "with each pair that turns less than 1 deg per m (0: "
                                                               "off; default 0.03; not for phase-correlation)"),
    altitude_from: str = _altitude_from_option(),
    max_rate: Optional[str] = typer.Option(None, "--max-rate", help="Hz: pair frames at most this often; auto "
                                                                    "(default): where the dive's median pair moves "
                                                                    "0.2 m or turns 0.8 deg; 0: every frame"),
) -> None:
    """Sonar odometry (x, y, yaw): odometry/<sonar>.csv and trajectories/<sonar>.tum."""
    from .config import SonarOdometryConfig
    from .pipeline import run_sonar_odometry

    given = {"range_blur_sigma": range_blur} if range_blur is not None else {}
    if range_profile is not None:
        given["range_profile"] = range_profile
    if relief_sigma is not None:
        given["relief_sigma"] = relief_sigma
    if ice_slope_sigma is not None:
        given["ice_slope_sigma"] = ice_slope_sigma
    opts = {"method": method, **({"max_rate": max_rate} if max_rate is not None else {})}  # pydantic reads "2.5" as 2.5
    cfg = _validated(SonarOdometryConfig, {**opts, **given}, None, "icenav odometry sonar options")
    res = _with_progress(f"sonar odometry ({method})",
                         lambda cb: run_sonar_odometry(dataset, out, method, sensor, altitude, progress=cb,
                                                       params=cfg.params(), altitude_from=altitude_from,
                                                       max_rate=cfg.max_rate))
    from .evaluate_run import frames_paired_text

    paired = frames_paired_text(res)
    frames = f" ({paired}{'; --max-rate 0 pairs every frame' if res['pairs'] == 0 else ''})" if paired else ""
    typer.echo(f"{res['valid']} of {res['pairs']} frame pairs valid{frames} (altitude: {res['altitude']}); "
               f"wrote {res['csv']} and {res['tum']}")
    from .io.dataset import Dataset

    _truth_summary(res["trajectory"], Dataset(dataset, check_images=False))


def _truth_summary(traj, ds) -> None:
    """One line of the dissertation's maximum accumulated errors, when the dataset has truth."""
    if ds is None or not ds.has_truth:
        return
    from .evaluation.metrics import dissertation_errors

    e = dissertation_errors(traj, ds.truth_poses())
    m = e.max_accumulated
    pct = lambda a: f"{a.percent:.3f} %" if a.percent is not None else "-"  # noqa: E731
    typer.echo(f"against truth ({e.distance:.1f} m, {e.rotation_deg:.1f} deg): max accumulated error "
               f"x {m['x'].metres_or_deg:.3f} m ({pct(m['x'])}), y {m['y'].metres_or_deg:.3f} m ({pct(m['y'])}), "
               f"yaw {m['yaw'].metres_or_deg:.3f} deg ({pct(m['yaw'])})")


@odometry_app.command("camera")
def odometry_camera(
    dataset: Path = typer.Argument(..., help="dataset folder"),
    out: Path = typer.Option(..., "--out", "-o", help="run folder"),
    camera: Optional[str] = typer.Option(None, help="camera id (default: the first up-looking camera, else the first, as icenav run)"),
    method: Optional[str] = typer.Option(None, help="auto | homography | essential (default: the run config's, "
                                                    "`icenav config dump`: homography)"),
    altitude: Optional[float] = typer.Option(None, help="m below the ice, when the dataset has no nav/altitude.csv"),
    keyframe_max: Optional[int] = typer.Option(None, help="frames a keyframe is tracked against (0: frame to frame, "
                                                          "as chapter 5; default 10)"),
    image_scale: Optional[float] = typer.Option(None, help="track on frames resized by this factor (0.5: twice as "
                                                           "fast; default 1)"),
    refine: Optional[str] = typer.Option(None, help="ecc (default): refine each metric fit by aligning the whole "
                                                    "frames | none"),
    altitude_from: str = _altitude_from_option(),
) -> None:
    """Camera odometry (6-DOF): odometry/<camera>.csv and a trajectory (metric, or marked .unscaled).
    What is not given is the run config's default, as ``icenav run`` does."""
    from .config import CameraOdometryConfig
    from .pipeline import run_camera_odometry

    given = {"method": method, "keyframe_max": keyframe_max, "image_scale": image_scale, "refine": refine}
    cfg = _validated(CameraOdometryConfig, {k: v for k, v in given.items() if v is not None},
                     None, "icenav odometry camera options")
    res = _with_progress(f"camera odometry ({cfg.method})",
                         lambda cb: run_camera_odometry(dataset, out, camera, cfg.method, altitude, progress=cb,
                                                        params=cfg.params(), altitude_from=altitude_from))
    typer.echo(f"{res['valid']} of {res['pairs']} frame pairs valid (altitude: {res['altitude']}); wrote {res['csv']} and {res['tum']}"
               f"{'' if res['scale_known'] else ' (unit-scale translations: directions, not metres)'}")


def _config_section(config: Optional[Path], section: str) -> dict:
    """The ``section:`` mapping of a YAML config file ({} without a file); a bad file is one line."""
    if config is None:
        return {}
    from .core.errors import IcenavError
    from .io.files import read_yaml

    try:
        return (read_yaml(config) or {}).get(section, {}) or {}
    except IcenavError as e:
        _fail(str(e))


def _validated(model, values: dict, config: Optional[Path], what: str):
    """``model(**values)``; a validation error is one line naming the file (or the options) and field."""
    from pydantic import ValidationError

    from .config import format_validation_error

    try:
        return model(**values)
    except ValidationError as e:
        _fail(format_validation_error(str(config) if config else what, e))


from .sonar.loops import LoopParams as _LoopParams  # noqa: E402  (the loops command's help shows its defaults)

_LOOP_DEFAULTS = _LoopParams()


@app.command("loops")
def loops_cmd(
    dataset: Path = typer.Argument(..., help="dataset folder"),
    out: Path = typer.Option(..., "--out", "-o", help="run folder with odometry/<sonar>.csv"),
    sensor: Optional[str] = typer.Option(None, help="sonar id (default: the first)"),
    altitude: Optional[float] = typer.Option(None, help="m below the ice, when the dataset has no nav/altitude.csv"),
    max_distance: Optional[float] = typer.Option(None, help="m: how near the dead reckoning must bring a frame back "
                                                            f"to an earlier one (default {_LOOP_DEFAULTS.max_distance:g})"),
    max_yaw: Optional[float] = typer.Option(None, help=f"deg: ... and to its heading (default {_LOOP_DEFAULTS.max_yaw_deg:g})"),
) -> None:
    """Sonar loop closures: frames that revisit an earlier frame's pose, registered against it and checked
    against the dead reckoning; loops/<sonar>.csv, which `icenav fuse` then uses."""
    from .pipeline import find_sonar_loops

    given = {k: v for k, v in dict(max_distance=max_distance, max_yaw_deg=max_yaw).items() if v is not None}
    res = _with_progress("sonar loops", lambda cb: find_sonar_loops(dataset, out, sensor, given, altitude, progress=cb))
    typer.echo(f"{res['valid']} of {res['candidates']} revisits registered as loops; wrote {res['csv']}")


@app.command("fuse")
def fuse_cmd(
    run: Path = typer.Argument(..., help="run folder with odometry/<sonar>.csv and/or odometry/<camera>.csv"),
    dataset: Optional[Path] = typer.Option(None, help="dataset for nav/ aiding and truth (default: the one the odometry ran on)"),
    config: Optional[Path] = typer.Option(None, help="YAML with a 'fusion:' section (see FusionConfig)"),
    smoother: Optional[str] = typer.Option(None, help="batch | isam2 | fixed-lag"),
    noise: Optional[str] = typer.Option(None, help="covariance (default: each estimator's own) | inliers (Tables 24-25)"),
    robust: Optional[str] = typer.Option(None, help="none | huber | cauchy"),
    lag: Optional[float] = typer.Option(None, help="s, fixed-lag window"),
    sonar: Optional[str] = typer.Option(None, help="sonar table id, when the run has several"),
    camera: Optional[str] = typer.Option(None, help="camera table id, when the run has several"),
    depth: Optional[bool] = typer.Option(None, "--depth/--no-depth", help="depth aiding from nav/depth.csv"),
    heading: Optional[bool] = typer.Option(None, "--heading/--no-heading", help="heading aiding from nav/heading.csv"),
    altitude: Optional[bool] = typer.Option(None, "--altitude/--no-altitude", help="altitude-change aiding"),
) -> None:
    """Factor-graph fusion of a run's odometry: trajectories/fused.tum and fusion/nodes.csv."""
    from .config import FusionConfig
    from .pipeline import run_fusion

    base = _config_section(config, "fusion")
    over = {k: v for k, v in dict(smoother=smoother, noise=noise, robust=robust, lag=lag).items() if v is not None}
    aid = {k: v for k, v in dict(depth=depth, heading=heading, altitude=altitude).items() if v is not None}
    if aid:
        over["aiding"] = {**base.get("aiding", {}), **aid}
    cfg = _validated(FusionConfig, {**base, **over}, config, "fusion options")
    res = _with_progress(f"fusion ({cfg.smoother})", lambda cb: run_fusion(run, dataset, cfg, sonar, camera, progress=cb))
    dropped = ", ".join(f"{v} {k}" for k, v in res["dropped"].items())
    loops = f"; {res['loops']} loop closures" if res["loops"] else ""
    typer.echo(f"{res['nodes']} nodes in {res['seconds']:.2f} s ({res['nodes_per_s']:.0f} nodes/s){loops}; wrote {res['tum']} "
               f"and {res['nodes_csv']}{f'; dropped {dropped}' if dropped else ''}")
    from .evaluate_run import adaptation_text, loop_calibration_text

    if bias := adaptation_text(res):
        typer.echo(f"camera against the sonar (fitted): {bias}")
    if cal := loop_calibration_text(res.get("loop_calibration")):
        typer.echo(f"the loops on each sensor's heading: {cal}")
    _truth_summary(res["trajectory"], res["dataset"])


@app.command("map")
def map_cmd(
    run: Path = typer.Argument(..., help="run folder: results go to RUN/mapping (a fused trajectory is read from RUN/trajectories)"),
    dataset: Path = typer.Option(..., "--dataset", "-d", help="dataset folder with the camera frames"),
    trajectory: str = typer.Option("auto", help="auto (fused, else truth) | fused | truth | none | a run trajectory name | a .tum path"),
    camera: Optional[str] = typer.Option(None, help="camera id, when the dataset has several"),
    config: Optional[Path] = typer.Option(None, help="YAML with a 'mapping:' section (see MappingConfig; Table 13 defaults)"),
    altitude: Optional[float] = typer.Option(None, help="m to the ice when the dataset has no nav/altitude.csv"),
    every: int = typer.Option(1, min=1, help="map every n-th frame"),
) -> None:
    """Texture and anomaly mapping along the trajectory (dissertation chapter 6): mapping/frames.csv,
    anomalies.geojson, detections.coco.json, frames_of_interest.csv, figures, and scores when the
    dataset has truth."""
    from .config import MappingConfig
    from .map_run import run_mapping

    cfg = _validated(MappingConfig, _config_section(config, "mapping"), config, "mapping options")
    res = _with_progress("mapping", lambda cb: run_mapping(dataset, run, trajectory, cfg, camera, altitude, every, progress=cb))
    for w in res["warnings"]:
        typer.echo(f"warning: {w}", err=True)
    skipped = sum(res["skipped"].values())
    typer.echo(f"{res['valid']} of {res['frames']} frames mapped ({skipped} skipped); trajectory: {res['trajectory']}; "
               f"mapped anomalies: " + ", ".join(f"{d} {n}" for d, n in res["mapped_anomalies"].items()) +
               f"; wrote {res['dir']}")
    if res.get("scores_full"):
        sc = res["scores_full"]
        for d, v in sc["detectors"].items():
            typer.echo(f"  {d:15s} found {v['found']}/{sc['anomalies_visible']} ({v['found_pct']:.1f} %), "
                       f"false frames {v['false_frames_pct']:.2f} %")
        m = sc["mapped"]
        if m["median_error_m"] is not None:
            typer.echo(f"  mapped centroids: median error {m['median_error_m']:.3f} m, within 0.5 m {m['within_0_5_m_pct']:.1f} %")


@app.command("run")
def run_cmd(
    dataset: Optional[Path] = typer.Argument(None, help="dataset folder (not needed with --resume)"),
    out: Path = typer.Option(..., "--out", "-o", help="run folder"),
    config: Optional[Path] = typer.Option(None, help="YAML run configuration (icenav config dump prints the defaults)"),
    resume: bool = typer.Option(False, "--resume", help="continue an interrupted run from its last checkpoint"),
    rerun: Optional[Path] = typer.Option(None, "--rerun", help="also write a rerun recording (.rrd) for interactive review"),
) -> None:
    """One pass over a dive: sonar and camera odometry, streaming fusion and mapping, written as they go."""
    from .config import RunConfig, load_yaml_config
    from .core.errors import IcenavError
    from .streaming import run_dive

    try:
        if resume:
            if config is not None:
                _fail("--resume continues with the run's own config.yaml; --config cannot change it")
            cfg = None
        else:
            if dataset is None:
                _fail("give the DATASET folder (or --resume OUT)")
            cfg = load_yaml_config(config, RunConfig) if config else RunConfig()
    except IcenavError as e:
        _fail(str(e))
    from .evaluate_run import adaptation_text, frames_paired_text, loop_calibration_text

    res = _with_progress("resuming" if resume else "run", lambda cb: run_dive(dataset, out, cfg, resume, progress=cb))
    parts = [f"{res['frames']} frames in {res['wall_s']:.1f} s ({res['real_time_factor']:.1f}x real time)"]
    for name in ("sonar", "camera"):
        if name in res:
            r = res[name]
            every = f" ({paired})" if (paired := frames_paired_text(r)) else ""
            parts.append(f"{name} {r['sensor']}: {r['valid']} of {r['pairs']} pairs valid{every}")
    parts.append(f"{res['fused_nodes']} fused nodes")
    if res.get("altitude"):
        parts.append(f"altitude from {res['altitude']}")
    if res.get("loops", {}).get("valid"):
        parts.append(f"{res['loops']['valid']} loop closures (of {res['loops']['candidates']} revisits): "
                     f"{res['loops']['trajectory']}")
    if cal := loop_calibration_text(res.get("loops", {}).get("calibration")):
        parts.append(f"the loops on each sensor's heading: {cal}")

    if bias := adaptation_text(res):
        parts.append(f"camera against the sonar: {bias}")
    if "mapping" in res:
        parts.append("mapped anomalies " + ", ".join(f"{d} {n}" for d, n in res["mapping"]["mapped_anomalies"].items()))
    typer.echo("; ".join(parts) + f"; wrote {out}")
    if rerun is not None:
        from .io.rerun_export import write_recording

        try:
            typer.echo(f"wrote {write_recording(out, rerun)}")
        except IcenavError as e:
            _fail(str(e))


@app.command("evaluate")
def evaluate_cmd(
    run: Path = typer.Argument(..., help="run folder"),
    truth: Optional[Path] = typer.Option(None, "--truth", "-t", help="dataset with truth/ (default: the one the run used)"),
) -> None:
    """Errors against the truth: metrics.json and metrics.md (APE/RPE through evo, drift, the
    dissertation's Tables 22-23 figures, the heading each trajectory gained per ice type, odometry
    rejections, mapping scores)."""
    from .core.errors import IcenavError
    from .evaluate_run import by_ice_line, evaluate_run, loops_line, trajectory_line

    try:
        m = evaluate_run(run, truth)
    except IcenavError as e:
        _fail(str(e))
    for name, t in m["trajectories"].items():
        typer.echo(trajectory_line(name, t))
    for name, shares in ((m.get("by_ice") or {}).get("trajectories") or {}).items():
        if "error" not in shares and len(shares) > 1:  # one ice type: the line above says it all
            typer.echo(by_ice_line(name, shares))
    for name, lp in (m.get("loops") or {}).items():
        typer.echo(loops_line(name, lp))
    typer.echo(f"wrote {run / 'metrics.json'} and {run / 'metrics.md'}")


@app.command("report")
def report_cmd(
    run: Path = typer.Argument(..., help="run folder"),
    truth: Optional[Path] = typer.Option(None, "--truth", "-t", help="dataset with truth/ (default: the one the run used)"),
    screenshot: Optional[Path] = typer.Option(None, help="also a PNG of the page rendered in headless Chromium"),
) -> None:
    """One self-contained report.html: trajectories over the truth, yaw, error over distance, inliers and
    rejected stretches, texture/colour/anomaly maps with thumbnails, frames of interest, metrics."""
    from .core.errors import IcenavError
    from .report_run import write_report

    try:
        path = write_report(run, truth)
        typer.echo(f"wrote {path} ({path.stat().st_size / 1e6:.1f} MB, self-contained: open it from disk)")
        if screenshot is not None:
            from .io.browser import screenshot as shoot

            typer.echo(f"wrote {shoot(path, screenshot)}")
    except IcenavError as e:
        _fail(str(e))


@app.command("batch")
def batch_cmd(
    dives: list[Path] = typer.Argument(..., help="dataset folders"),
    out: Path = typer.Option(..., "--out", "-o", help="folder for one run folder per dive and batch.yaml"),
    scheduler: Optional[str] = typer.Option(None, help="Dask scheduler address (default: a local cluster)"),
    workers: int = typer.Option(2, min=1, help="local cluster worker processes"),
    chunk: int = typer.Option(600, min=10, help="frame pairs per odometry chunk of a long dive (dives are split only when fewer than the workers)"),
    config: Optional[Path] = typer.Option(None, help="YAML run configuration for every dive"),
) -> None:
    """Many dives on Dask (long dives' odometry in chunks); each result equals running the dive alone."""
    from .batch import run_batch
    from .config import RunConfig, load_yaml_config
    from .core.errors import IcenavError

    try:
        cfg = load_yaml_config(config, RunConfig) if config else RunConfig()
    except IcenavError as e:
        _fail(str(e))
    res = _with_progress("batch", lambda cb: run_batch(dives, out, cfg, scheduler, workers, chunk, progress=cb))
    for name, r in res["dives"].items():
        typer.echo(f"{name:24s} {r['state']}" + (f": {r['frames']} frames in {r['wall_s']:.1f} s" if r["state"] == "finished"
                                                 else f": {r['error']}"))
    failed = sum(r["state"] != "finished" for r in res["dives"].values())
    typer.echo(f"{len(res['dives']) - failed} of {len(res['dives'])} dives in {res['wall_s']:.1f} s; wrote {out / 'batch.yaml'}")
    if failed:
        raise typer.Exit(1)


config_app = typer.Typer(no_args_is_help=True, help="Run configuration.")
app.add_typer(config_app, name="config")


@config_app.command("dump")
def config_dump() -> None:
    """Print the default run configuration as YAML (edit it, pass it to icenav run --config)."""
    import yaml

    from .config import RunConfig

    typer.echo(yaml.safe_dump(RunConfig().model_dump(mode="json"), sort_keys=False), nl=False)


def main() -> None:
    app()


if __name__ == "__main__":  # pragma: no cover
    main()
