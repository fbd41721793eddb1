"""``uasim render``: LIDAR scans and camera frames of a scene at a pose or along a trajectory."""

from __future__ import annotations

import click

from uasim.cli._help import PresetsCommand, render_sensor_names


@click.command("render", cls=PresetsCommand, presets={"--sensor": render_sensor_names})
@click.argument("scene", type=click.Path(dir_okay=False))
@click.option("--pose", help="X,Y,Z,YAW_DEG[,PITCH_DEG,ROLL_DEG]: one pose (metres, degrees; yaw 0 = east).")
@click.option("--trajectory", type=click.Path(dir_okay=False), help="A flown trajectory.csv (t_s, x_m, y_m, z_m, psi_rad, ...).")
@click.option("--rate", "rate_hz", type=float, help="Frames per second along --trajectory [Hz].")
@click.option("--sensor", "sensors", multiple=True, required=True, help="Sensor preset name or .toml file (repeatable).")
@click.option("--format", "formats", default="ply", show_default=True, help="LIDAR formats, comma-separated: ply,kitti,las.")
@click.option("--frame", type=click.Choice(["world", "sensor"]), default="world", show_default=True,
              help="Coordinates of LIDAR points.")
@click.option("--seed", type=int, default=0, show_default=True, help="Root random seed.")
@click.option("--quiet", is_flag=True, help="No progress on stderr.")
@click.option("-o", "--output", "out_dir", type=click.Path(file_okay=False),
              help="Output folder; a folder uasim wrote is replaced whole.  [required]")
@click.option("--out", "old_out_dir", hidden=True, type=click.Path(file_okay=False))  # the old name of --output
@click.option("--overwrite", is_flag=True, help="Also replace an output folder (or --bag folder) that uasim did not write.")
@click.option("--renderer", type=click.Choice(["uasim", "cycles"]), default=None,
              help="RGB cameras' renderer: uasim's own, or Blender's Cycles (needs Blender's Python module, see "
                   "the README) [default: each camera file's renderer].")
@click.option("--bag", default=None, type=click.Path(),
              help="With --trajectory: also write the scans and frames as a ROS 2 bag (a rosbag2 folder, or a .mcap file).")
def render(scene, pose, trajectory, rate_hz, sensors, formats, frame, seed, quiet, out_dir, old_out_dir, overwrite,
           renderer, bag):
    """Render sensors in SCENE (USD, OBJ, PLY, GLB) at --pose, or along --trajectory at --rate."""
    from uasim.scenes.render import load_trajectory_frames, parse_pose, render as render_scene, with_renderer
    from uasim.errors import InputError

    if out_dir is None and old_out_dir is None:
        raise click.MissingParameter(param_hint="'-o' / '--output'", param_type="option")
    if out_dir is not None and old_out_dir is not None:
        raise InputError("give the output folder once, as -o/--output (--out is its old name)")
    out_dir = old_out_dir if out_dir is None else out_dir

    if (pose is None) == (trajectory is None):
        raise InputError("give exactly one of --pose or --trajectory")
    if trajectory is not None:
        if rate_hz is None:
            raise InputError("--trajectory needs --rate HZ")
        times_s, poses = load_trajectory_frames(trajectory, rate_hz)
    else:
        if rate_hz is not None:
            raise InputError("--rate applies to --trajectory only")
        if bag is not None:
            raise InputError("--bag applies to --trajectory only (a recording along a flown path)")
        poses, times_s = parse_pose(pose)[None], [0.0]
    if renderer is not None:
        sensors = with_renderer(sensors, renderer)
    from uasim.cli._progress import PhaseReporter

    with PhaseReporter(enabled=not quiet) as phase:
        if bag is not None:
            from uasim.ros.record import record_render as render_scene  # the same render, and the bag
        kwargs = {} if bag is None else {"bag": bag}
        written = render_scene(scene, poses=poses, times_s=times_s, sensors=list(sensors), out_dir=out_dir,
                               formats=formats, frame=frame, seed=seed, phase=phase,
                               overwrite=overwrite, **kwargs)
    for name, paths in written.items():
        if len(poses) > 1:  # one folder per sensor
            click.echo(f"{name}: {len(poses)} frames in {paths[0] if len(paths) == 1 else paths[0].parent}")
        else:
            for path in paths:
                click.echo(f"{name}: {path}")
    if bag is not None:
        click.echo(f"bag: {bag}")
