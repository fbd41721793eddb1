"""``uasim fly``: fly an aircraft with a sensor suite through a forest and report the mission."""

from __future__ import annotations

import click

from uasim.cli._help import PresetsCommand, aircraft_names, mission_names, sensor_names


@click.command(cls=PresetsCommand,
               presets={"--mission": mission_names, "--aircraft": aircraft_names, "--sensor": sensor_names})
@click.option("--scene", default=None, type=click.Path(dir_okay=False),
              help="USD scene to fly in [default: generate a 1 km forest at 0.001 trees/m^2].")
@click.option("--mission", default=None, help="Mission TOML file or shipped mission name [default: a 200 m loop].")
@click.option("--aircraft", default="default", show_default=True, help="Aircraft TOML file or shipped name.")
@click.option("--sensor", "sensors", multiple=True,
              help="Sensor preset or TOML file; repeat for a suite [default: mems-imu, generic-2d, mv-global-shutter].")
@click.option("--guidance", type=click.Choice(["pid", "l1"]), default=None, help="Lateral guidance [default: pid].")
@click.option("--seed", type=int, default=0, show_default=True,
              help="Root seed of the run: the forest and the noise are drawn from it.")
@click.option("--forest-seed", type=int, default=None,
              help="Seed of the generated forest (as `uasim forest generate --seed`) [default: from --seed].")
@click.option("--noise-seed", type=int, default=None, help="Seed of the sensor noise and wind [default: from --seed].")
@click.option("--avoidance", type=click.Choice(["receding-horizon", "arc-fan", "none"]), default=None,
              help="Obstacle avoidance on the vehicle's map [default: receding-horizon].")
@click.option("--feasibility", is_flag=True,
              help="First ask the feasibility reference whether any path through the mission exists.")
@click.option("--quiet", is_flag=True, help="No progress on stderr.")
@click.option("-o", "--output", "output", default=None, type=click.Path(file_okay=False),
              help="Report folder [default: runs/<timestamp>]; a folder uasim wrote is replaced whole.")
@click.option("--overwrite", is_flag=True, help="Also replace an output folder (or --bag folder) that uasim did not write.")
@click.option("--bag", default=None, type=click.Path(),
              help="Also record the flight as a ROS 2 bag: a rosbag2 folder, or a file ending in .mcap.")
@click.option("--cameras", is_flag=True, help="Render the suite's cameras along the flight at their rates into --bag.")
def fly(scene, mission, aircraft, sensors, guidance, seed, forest_seed, noise_seed, avoidance, feasibility, quiet,
        output, overwrite, bag, cameras) -> None:
    """Fly a mission and write summary.json, trajectory.csv, lidar_map.ply, map.png and power.png."""
    import time
    from pathlib import Path

    from uasim.cli._progress import PhaseReporter
    from uasim.fileio import check_output_dir

    out = Path(output) if output else Path("runs") / time.strftime("%Y%m%d-%H%M%S")
    sim = {}
    if guidance is not None:
        sim["guidance"] = {"lateral": guidance}
    if avoidance is not None:
        sim["avoidance"] = {"enabled": False} if avoidance == "none" else {"method": avoidance}
    with PhaseReporter(enabled=not quiet) as phase:
        phase("checking the inputs")  # imports, and every name and file resolved (a bad one ends here, silently)
        from uasim.pipeline import DEFAULT_SENSORS, FlyConfig, run_flight, write_flight_outputs

        config = FlyConfig(scene=scene, mission=mission, aircraft=aircraft,
                           sensors=tuple(sensors) if sensors else DEFAULT_SENSORS, seed=seed,
                           forest_seed=forest_seed, noise_seed=noise_seed, sim=sim or None, feasibility=feasibility)
        if out == Path("runs") / out.name:
            out.parent.mkdir(exist_ok=True)
        check_output_dir(out, overwrite=overwrite)  # before the flight, not after it
        run = run_flight(config, phase=phase, bag=bag, cameras=cameras, overwrite=overwrite)
        write_flight_outputs(run, out, overwrite=overwrite, phase=phase)
    s = run.summary
    click.echo(f"outcome            {s['outcome']}")
    click.echo(f"waypoints          {s['waypoints_reached']}/{s['waypoints_total']}")
    click.echo(f"energy used        {s['energy_used_j'] / 3600:.2f} Wh (sensors {s['sensor_energy_j'] / 3600:.2f} Wh)")
    click.echo(f"distance, duration {s['distance_m']:.0f} m, {s['duration_s']:.1f} s")
    click.echo(f"min clearance      {s['min_clearance_m']:.2f} m; avoidance manoeuvres {s['avoidance_maneuvers']}")
    if s.get("collision"):
        c = s["collision"]
        when = "" if c["in_map_before_s"] is None else f", {c['in_map_before_s']:.1f} s before"
        click.echo(f"collision          {c['what']} at t = {c['t_s']:.1f} s; "
                   + (f"in the map{when}" if c["in_map"] else "not in the map"))
    if s.get("feasibility"):
        f = s["feasibility"]
        path = "" if f["path_length_m"] is None else f" (reference path {f['path_length_m']:.0f} m, {f['path_time_s']:.0f} s)"
        click.echo(f"feasible           {f['feasible']}{path}")
    frac = s["map"].get("fraction_detected")
    if frac is not None:
        click.echo(f"trees detected     {s['map']['trees_detected']}/{s['map']['trees_in_range']} in range ({frac:.0%}), "
                   f"{s['map']['hits_per_detected_tree']:.0f} hits per tree")
    click.echo(f"report             {out / 'summary.json'} (map.png, power.png, trajectory.csv, lidar_map.ply)")
    if bag:
        click.echo(f"bag                {bag}")
