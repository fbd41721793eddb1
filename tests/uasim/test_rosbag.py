"""ROS 2 recordings (uasim.ros), read back with other libraries than rosbags' writer: ``mcap`` with its
ROS 2 decoder, and rosbags' AnyReader."""

import dataclasses
import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from uasim.errors import InputError
from uasim.forestgen.forest import ForestConfig
from uasim.pipeline import FlyConfig, run_flight, write_flight_outputs
from uasim.ros.bag import EPOCH_NS

CAMERA = "mv-global-shutter"
SENSORS = ("mems-imu", "gnss-m8n", "generic-2d", CAMERA)
SMALL_CAMERA = {"width_px": 32, "height_px": 24, "rate_hz": 2.0}


def _config(**kw):
    forest = ForestConfig(size_m=(300.0, 300.0), density_per_m2=0.002, clearing_radius_m=10.0)
    return FlyConfig(forest=forest, forest_seed=3, seed=3, sensors=SENSORS, mission_overrides={"max_duration_s": 6.0},
                     sensor_overrides={CAMERA: SMALL_CAMERA}, **kw)


class _Capture:
    """Keeps what the simulator handed the recorder: each scan's pose and world hits."""

    scans: list = []


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    import uasim.ros.record as record

    original = record.flight_recorder

    def capturing(range_sensors, map_resolution_m):
        recorder = original(range_sensors, map_resolution_m)
        scanned = recorder.scanned

        def keep(index, t_s, world_from_body, scan):
            _Capture.scans.append((index, t_s, world_from_body.copy(), scan.hits_w.copy()))
            scanned(index, t_s, world_from_body, scan)

        recorder.scanned = keep
        return recorder

    record.flight_recorder = capturing
    try:
        tmp = tmp_path_factory.mktemp("bag")
        run = run_flight(_config(), bag=tmp / "flight", cameras=True)
    finally:
        record.flight_recorder = original
    write_flight_outputs(run, tmp / "report")
    return run, tmp


def _messages(path: Path) -> dict[str, list]:
    """topic -> [(log_time_ns, decoded message)], read with mcap and mcap-ros2-support."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    mcap = path / f"{path.name}.mcap" if path.is_dir() else path
    out: dict[str, list] = {}
    with open(mcap, "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        for _, channel, message, decoded in reader.iter_decoded_messages():
            out.setdefault(channel.topic, []).append((message.log_time, decoded))
    return out


def _mcap_summary(path: Path):
    from mcap.reader import make_reader

    with open(path / f"{path.name}.mcap", "rb") as fh:
        reader = make_reader(fh)
        return reader.get_summary(), {m.name: m.metadata for m in reader.iter_metadata()}


def test_types_frames_and_qos(flight):
    from rosbags.highlevel import AnyReader

    run, tmp = flight
    bag = tmp / "flight"
    assert sorted(p.name for p in bag.iterdir()) == ["flight.mcap", "metadata.yaml", "uasim-manifest.json"]
    with AnyReader([bag]) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        qos = {c.topic: c.ext.offered_qos_profiles for c in reader.connections}
    assert types == {
        "/clock": "rosgraph_msgs/msg/Clock", "/tf": "tf2_msgs/msg/TFMessage", "/tf_static": "tf2_msgs/msg/TFMessage",
        "/uav/odom": "nav_msgs/msg/Odometry", "/uav/imu/mems-imu": "sensor_msgs/msg/Imu",
        "/uav/gnss/gnss-m8n": "sensor_msgs/msg/NavSatFix", "/uav/battery": "sensor_msgs/msg/BatteryState",
        "/uav/power": "diagnostic_msgs/msg/DiagnosticArray",
        "/uav/lidar/generic-2d/points": "sensor_msgs/msg/PointCloud2",
        "/uav/lidar/generic-2d/scan": "sensor_msgs/msg/LaserScan",
        f"/uav/camera/{CAMERA}/image_raw": "sensor_msgs/msg/Image", f"/uav/camera/{CAMERA}/depth": "sensor_msgs/msg/Image",
        f"/uav/camera/{CAMERA}/camera_info": "sensor_msgs/msg/CameraInfo", "/uav/map": "nav_msgs/msg/OccupancyGrid",
        "/uav/plan": "nav_msgs/msg/Path", "/forest/trees": "visualization_msgs/msg/MarkerArray",
    }
    for topic in ("/tf_static", "/forest/trees", "/uav/map"):
        assert qos[topic][0].durability.name == "TRANSIENT_LOCAL" and qos[topic][0].depth == 1
    assert qos["/tf"][0].durability.name == "VOLATILE"
    summary, metadata = _mcap_summary(bag)
    channels = {c.topic: c for c in summary.channels.values()}
    assert "durability: transient_local" in channels["/tf_static"].metadata["offered_qos_profiles"]
    assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}
    # The run's config and summary as MCAP metadata.
    assert json.loads(metadata["uasim.summary"]["outcome"]) == run.summary["outcome"]
    assert json.loads(metadata["uasim.summary"]["energy_used_j"]) == run.summary["energy_used_j"]
    assert json.loads(metadata["uasim.config"]["seed"]) == 3
    assert json.loads(metadata["uasim.config"]["mission"])["origin_lat_deg"] == 48.0

    msgs = _messages(bag)
    (_, static), = msgs["/tf_static"]
    pairs = {(t.header.frame_id, t.child_frame_id) for t in static.transforms}
    assert pairs == {("map", "odom"), ("base_link", "mems-imu_link"), ("base_link", "gnss-m8n_link"),
                     ("base_link", "generic-2d_link"), ("base_link", f"{CAMERA}_link"),
                     (f"{CAMERA}_link", f"{CAMERA}_optical")}
    optical = next(t.transform.rotation for t in static.transforms if t.child_frame_id.endswith("_optical"))
    # The optical z axis (forward) is the mount's x axis: q = (-1/2, 1/2, -1/2, 1/2).
    assert np.allclose([optical.x, optical.y, optical.z, optical.w], [-0.5, 0.5, -0.5, 0.5])
    _, odom = msgs["/uav/odom"][0]
    assert (odom.header.frame_id, odom.child_frame_id) == ("odom", "base_link")
    assert msgs["/uav/lidar/generic-2d/points"][0][1].header.frame_id == "generic-2d_link"
    assert msgs[f"/uav/camera/{CAMERA}/image_raw"][0][1].header.frame_id == f"{CAMERA}_optical"
    assert msgs["/uav/map"][0][1].header.frame_id == "map"
    info = msgs[f"/uav/camera/{CAMERA}/camera_info"][0][1]
    assert info.distortion_model == "plumb_bob" and (info.width, info.height) == (32, 24)
    # Stamps: the fixed epoch plus sim time, the same in headers and log times.
    for topic, entries in msgs.items():
        for log_ns, m in entries:
            stamp = getattr(m, "header", None) or (m.transforms[0].header if hasattr(m, "transforms") else None)
            if stamp is not None:
                assert stamp.stamp.sec * 1_000_000_000 + stamp.stamp.nanosec == log_ns, topic
    assert msgs["/clock"][0][0] == EPOCH_NS
    trees = msgs["/forest/trees"][0][1].markers
    assert len(trees) == 2 * len(run.tree_table)
    assert {(m.ns, m.type) for m in trees} == {("trunks", 3), ("crowns", 2)}
    k = int(np.argmax(run.tree_table.height_m))
    trunk = next(m for m in trees if m.ns == "trunks" and m.id == int(run.tree_table.id[k]))
    assert trunk.scale.z == pytest.approx(run.tree_table.height_m[k])
    assert trunk.pose.position.x == pytest.approx(run.tree_table.x_m[k])
    # Each plan ends with the waypoints still to fly: the last is the return to the start.
    for _, path in msgs["/uav/plan"]:
        end = path.poses[-1].pose.position
        assert (end.x, end.y, end.z) == tuple(run.route_m[-1]) and path.header.frame_id == "map"


def test_message_counts_follow_rates_and_duration(flight):
    run, tmp = flight
    msgs = _messages(tmp / "flight")
    duration = run.summary["duration_s"]
    rows = len(run.trajectory["t_s"])
    for topic in ("/clock", "/tf", "/uav/odom", "/uav/battery", "/uav/power"):
        assert len(msgs[topic]) == rows
    assert rows == math.floor(duration * 20.0 + 1e-9) + 1  # the log rate, 20 Hz
    assert run.summary["outcome"] == "timeout"  # the scans at t = 0, 0.1, ..., 6 s; the last step logs no IMU
    assert len(msgs["/uav/lidar/generic-2d/points"]) == len(msgs["/uav/lidar/generic-2d/scan"]) == 61
    assert len(msgs["/uav/imu/mems-imu"]) == len(run.nav_log["mems-imu"]["t_s"]) == 60  # nav log at 10 Hz
    assert len(msgs["/uav/gnss/gnss-m8n"]) == len(run.nav_log["gnss-m8n"]["t_s"])
    assert len(msgs["/uav/map"]) == 7  # 1 Hz, t = 0..6 s
    assert len(msgs[f"/uav/camera/{CAMERA}/image_raw"]) == math.floor(duration * SMALL_CAMERA["rate_hz"] + 1e-9) + 1
    assert len(msgs["/tf_static"]) == len(msgs["/forest/trees"]) == 1


def test_point_clouds_are_the_simulated_scans(flight):
    from uasim.scenes.sensors import load_sensor

    run, tmp = flight
    msgs = _messages(tmp / "flight")["/uav/lidar/generic-2d/points"]
    mount = load_sensor("generic-2d").body_from_sensor()
    assert len(_Capture.scans) == len(msgs)
    assert sum(len(h) for *_, h in _Capture.scans) > 0
    for (log_ns, cloud), (_, t_s, world_from_body, hits_w) in zip(msgs, _Capture.scans):
        assert log_ns == EPOCH_NS + round(t_s * 1e9)
        names = [f.name for f in cloud.fields]
        assert names == ["x", "y", "z", "intensity", "t", "ring", "return_number", "instance_id"]
        dtype = np.dtype({"names": names, "formats": ["<f4"] * 5 + ["<u2", "u1", "<i4"],
                          "offsets": [f.offset for f in cloud.fields], "itemsize": cloud.point_step})
        points = np.frombuffer(bytes(cloud.data), dtype)
        assert len(points) == cloud.width == len(hits_w)
        w_from_s = world_from_body @ mount
        expected_s = (hits_w - w_from_s[:3, 3]) @ w_from_s[:3, :3]
        got = np.column_stack([points["x"], points["y"], points["z"]])
        # float32 precision: within a float32 spacing of the coordinate (the range is at most 30 m)
        assert np.all(np.abs(got - expected_s) <= 2 * np.spacing(np.float32(30.0)))
        assert np.all(points["return_number"] >= 1) and np.all((points["t"] >= 0) & (points["t"] < 0.1))
    scans = _messages(tmp / "flight")["/uav/lidar/generic-2d/scan"]
    assert len(scans) == len(msgs)
    for (_, scan), (_, cloud) in zip(scans, msgs):
        ranges = np.asarray(scan.ranges)
        assert len(ranges) == 360 and scan.angle_increment == pytest.approx(math.radians(1.0))
        points = np.frombuffer(bytes(cloud.data), np.dtype({"names": ["x", "y", "z"], "formats": ["<f4"] * 3,
                                                             "offsets": [0, 4, 8], "itemsize": cloud.point_step}))
        norms = np.sqrt(points["x"].astype(float) ** 2 + points["y"] ** 2 + points["z"] ** 2)
        # one return per beam for this scanner: the scan's finite ranges are the cloud's, beam by beam
        azimuth = np.rint(np.degrees(np.arctan2(points["y"], points["x"]))).astype(int) % 360
        assert np.isfinite(ranges).sum() == len(points)
        assert np.allclose(ranges[azimuth], norms, rtol=1e-6)


def test_odometry_is_the_trajectory_and_battery_the_summary(flight):
    from uasim.flightsim.trajectory import read_trajectory_csv
    from uasim.ros.flight import NOMINAL_PACK_VOLTAGE_V

    run, tmp = flight
    msgs = _messages(tmp / "flight")
    traj = read_trajectory_csv(tmp / "report" / "trajectory.csv")
    odom = msgs["/uav/odom"]
    pos = np.array([[m.pose.pose.position.x, m.pose.pose.position.y, m.pose.pose.position.z] for _, m in odom])
    assert np.allclose(pos, np.column_stack([traj["x_m"], traj["y_m"], traj["z_m"]]), atol=5e-4)  # mm in the CSV
    yaw = np.array([2 * math.atan2(m.pose.pose.orientation.z, m.pose.pose.orientation.w) for _, m in odom])
    err = (yaw - traj["psi_rad"] + np.pi) % (2 * np.pi) - np.pi
    assert np.all(np.abs(err) < 2e-5)  # level-ish flight: yaw about z dominates, CSV micro-radians
    t = np.array([(ns - EPOCH_NS) / 1e9 for ns, _ in odom])
    assert np.allclose(t, traj["t_s"], atol=5e-4)
    first, last = msgs["/uav/battery"][0][1], msgs["/uav/battery"][-1][1]
    used_j = (first.charge - last.charge) * NOMINAL_PACK_VOLTAGE_V * 3600.0
    assert used_j == pytest.approx(run.summary["energy_used_j"], rel=1e-4)
    battery_j = run.summary["aircraft"]["battery_wh"] * 3600
    assert last.percentage == pytest.approx(1.0 - run.summary["energy_used_j"] / battery_j, abs=1e-6)
    power = {kv.key: float(kv.value) for kv in msgs["/uav/power"][-1][1].status[0].values}
    assert power["energy_used_j"] == pytest.approx(run.summary["energy_used_j"], rel=1e-12)
    assert power["propulsion_power_w"] + power["sensor_power_w"] == pytest.approx(power["power_w"])
    assert power["sensor_power_w"] == pytest.approx(run.summary["sensor_power_w"])
    fix = msgs["/uav/gnss/gnss-m8n"][0][1]
    assert fix.latitude == pytest.approx(48.0, abs=1e-3) and fix.longitude == pytest.approx(8.0, abs=1e-3)


def test_render_bag_images_equal_the_png_frames(flight, tmp_path):
    from uasim.ros.record import record_render
    from uasim.scenes.render import trajectory_frames
    from uasim.scenes.sensors import load_sensor

    run, _ = flight
    scene = tmp_path / "forest.usdc"
    scene.write_bytes(run.forest_usd)
    times, poses = trajectory_frames(run.trajectory, 1.0)
    camera = dataclasses.replace(load_sensor(CAMERA), **SMALL_CAMERA)
    record_render(scene, poses=poses, times_s=times, sensors=[camera, "generic-2d"], out_dir=tmp_path / "out",
                  bag=tmp_path / "render.mcap", seed=1)
    msgs = _messages(tmp_path / "render.mcap")
    images = msgs[f"/uav/camera/{CAMERA}/image_raw"]
    assert len(images) == len(times) == len(msgs["/uav/lidar/generic-2d/points"]) == len(msgs["/tf"])
    for k, (_, image) in enumerate(images):
        assert image.encoding == "rgb8"
        rgb = np.frombuffer(bytes(image.data), np.uint8).reshape(image.height, image.width, 3)
        png = cv2.imread(str(tmp_path / "out" / CAMERA / "rgb" / f"{k:06d}.png"))[..., ::-1]
        assert np.array_equal(rgb, png)
        depth_msg = msgs[f"/uav/camera/{CAMERA}/depth"][k][1]
        assert depth_msg.encoding == "32FC1"
        depth = np.frombuffer(bytes(depth_msg.data), "<f4").reshape(image.height, image.width)
        saved = np.load(tmp_path / "out" / CAMERA / "depth" / f"{k:06d}.npy")
        assert np.array_equal(np.nan_to_num(depth, nan=0.0), saved)


def test_same_seed_same_bytes_and_recording_changes_nothing(flight, tmp_path):
    run, tmp = flight
    again = run_flight(_config(), bag=tmp_path / "flight", cameras=True)  # the name is in the bag's metadata
    for name in ("flight.mcap", "metadata.yaml", "uasim-manifest.json"):
        assert (tmp_path / "flight" / name).read_bytes() == (tmp / "flight" / name).read_bytes()
    strip = lambda s: json.dumps({k: v for k, v in s.items() if k != "versions"}, sort_keys=True, default=str)  # noqa: E731
    assert strip(again.summary) == strip(run.summary)
    plain = run_flight(_config())
    assert strip(plain.summary) == strip(run.summary)


def test_interrupted_recording_leaves_no_bag(tmp_path, monkeypatch):
    import uasim.ros.flight as flight_topics

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(flight_topics, "_write_maps", interrupted)
    config = dataclasses.replace(_config(), mission_overrides={"max_duration_s": 1.0})
    for bag in (tmp_path / "dir", tmp_path / "file.mcap"):
        with pytest.raises(KeyboardInterrupt):
            run_flight(config, bag=bag)
        assert list(tmp_path.iterdir()) == []


def test_failures_only_records_a_failed_run(tmp_path):
    config = dataclasses.replace(_config(), mission_overrides={"max_duration_s": 1.0})
    run = run_flight(config, bag=tmp_path / "b.mcap", bag_record="failures")
    assert run.summary["outcome"] == "timeout" and (tmp_path / "b.mcap").is_file()
    short = dataclasses.replace(_config(), mission_overrides={"waypoints_m": [[25.0, -25.0, 10.0]],
                                                              "return_to_origin": False})
    done = run_flight(short, bag=tmp_path / "d.mcap", bag_record="failures")
    assert done.summary["outcome"] == "completed" and not (tmp_path / "d.mcap").exists()
    with pytest.raises(InputError, match="unknown bag_record 'some'; choose one of: all, failures"):
        run_flight(config, bag=tmp_path / "c.mcap", bag_record="some")


def test_fly_and_render_cli_bad_bags(run_cli, tmp_path):
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_text("mine")
    for args, message in (
        (["fly", "--bag", str(other)], "bag: output folder .*other' exists and was not written by uasim"),
        (["fly", "--bag", str(tmp_path / "missing" / "x.mcap")], "bag: output folder .*missing' does not exist"),
        (["fly", "--cameras"], "give a bag"),
        (["render", "s.usd", "--pose", "0,0,1,0", "--sensor", "generic-2d", "--bag", "b"], "--bag applies to --trajectory"),
    ):
        result = run_cli(*args, "-o", str(tmp_path / "report"), "--quiet")
        assert result.code == 2, result.err
        assert len(result.err.strip().splitlines()) == 1 and result.err.startswith("uasim: error: ")
        import re
        assert re.search(message, result.err), result.err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["other"]
    assert [p.name for p in other.iterdir()] == ["notes.txt"]


def test_sweep_record_mode_is_checked():
    from uasim.sweep.spec import sweep_from_mapping

    with pytest.raises(InputError, match="unknown record 'some'.*none, failures, all"):
        sweep_from_mapping({"record": "some", "factors": [{"path": "seed", "levels": [0]}]})
    assert sweep_from_mapping({"record": "failures", "factors": []}).record == "failures"


def test_sweep_task_writes_the_bag_of_a_failed_run(tmp_path):
    from uasim.sweep.engine import bag_path, execute_run

    config = dataclasses.replace(_config(), mission_overrides={"max_duration_s": 1.0})
    bag = bag_path(tmp_path, 7)
    row = execute_run({"run_id": 7, "config": config, "run_fn": None, "bag": str(bag), "record": "failures"})
    assert row["outcome"] == "timeout" and row["error"] == ""
    assert bag.name == "run-000007.mcap" and bag.is_file()
    assert len(_messages(bag)["/uav/odom"]) == 21


def test_batched_messages_are_rosbags_own_serialisation(flight):
    from rosbags.highlevel import AnyReader

    from uasim.ros.bag import typestore

    _, tmp = flight
    store = typestore()
    batched = {"/clock", "/tf", "/uav/odom", "/uav/battery", "/uav/power", "/uav/imu/mems-imu", "/uav/gnss/gnss-m8n",
               "/uav/lidar/generic-2d/points", "/uav/lidar/generic-2d/scan", "/forest/trees", "/uav/plan"}
    with AnyReader([tmp / "flight"]) as reader:
        seen = set()
        for connection, _, raw in reader.messages(connections=[c for c in reader.connections if c.topic in batched]):
            seen.add(connection.topic)
            message = store.deserialize_cdr(raw, connection.msgtype)
            assert bytes(store.serialize_cdr(message, connection.msgtype)) == bytes(raw), connection.topic
    assert seen == batched


def test_map_snapshots_hold_every_observed_cell():
    from uasim.flightsim.mapping import OccupancyGrid
    from uasim.flightsim.protocols import RangeScan
    from uasim.ros.flight import FlightRecorder

    grid = OccupancyGrid((-100.0, -100.0, 100.0, 100.0), 0.5)
    angles = np.linspace(0.0, 2 * np.pi, 90, endpoint=False)
    ends = np.column_stack([20 + 15 * np.cos(angles), 10 + 15 * np.sin(angles), np.full(90, 5.0)])
    recorder = FlightRecorder([None], reach_m=15.0)
    for k, origin in enumerate([(20.0, 10.0), (-50.0, -40.0), (-45.0, -30.0)]):  # one scan a second, then a tick
        ends = np.column_stack([origin[0] + 15 * np.cos(angles), origin[1] + 15 * np.sin(angles), np.full(90, 5.0)])
        grid.update(RangeScan(origin_w=(*origin, 5.0), endpoints_w=ends, hit=np.arange(90) % (2 + k) == 0))
        recorder.ticked(float(k), (*origin, 5.0), grid)
        snap = recorder.maps[-1][1]
        full = np.full((grid.ny, grid.nx), -1, np.int16)
        h, w = snap["data"].shape
        full[snap["iy0"]: snap["iy0"] + h, snap["ix0"]: snap["ix0"] + w] = snap["data"]
        log = grid.log_odds
        assert np.array_equal(full == -1, log == 0)
        expected = np.rint(100.0 / (1.0 + np.exp(-log[log != 0].astype(float))))
        assert np.array_equal(full[log != 0], expected)
        assert full.max() > 50 and full[full >= 0].min() < 50  # occupied and free cells


def test_foxglove_layout_names_topics_the_default_suite_records(flight):
    layout = json.loads((Path(__file__).parents[2] / "examples" / "foxglove-uasim.json").read_text())
    text = json.dumps(layout["configById"])
    import re

    named = {m.split(".")[0] for m in re.findall(r'"(/(?:uav|forest)/[A-Za-z0-9_./-]+)"', text)}
    _, tmp = flight
    recorded = set(_messages(tmp / "flight"))
    assert named and named <= recorded, named - recorded
    assert {"3D", "Image", "Plot"} <= {key.split("!")[0] for key in layout["configById"]}


def test_fly_and_render_cli_write_bags(run_cli, flight, tmp_path):
    run, tmp = flight
    mission = tmp_path / "short.toml"
    mission.write_text("waypoints = [[60.0, -60.0, 10.0]]\nstart_m = [0.0, 0.0, 10.0]\nmax_duration_s = 2.0\n")
    result = run_cli("fly", "--mission", mission, "--sensor", "generic-2d", "-o", tmp_path / "report",
                     "--bag", tmp_path / "fly.mcap", "--quiet")
    assert result.code == 0, result.err
    assert f"bag                {tmp_path / 'fly.mcap'}" in result.out
    assert len(_messages(tmp_path / "fly.mcap")["/uav/lidar/generic-2d/points"]) == 21

    scene = tmp_path / "forest.usdc"
    scene.write_bytes(run.forest_usd)
    result = run_cli("render", scene, "--trajectory", tmp / "report" / "trajectory.csv", "--rate", "2",
                     "--sensor", "generic-2d", "-o", tmp_path / "frames", "--bag", tmp_path / "render", "--quiet")
    assert result.code == 0, result.err
    msgs = _messages(tmp_path / "render")
    assert len(msgs["/uav/lidar/generic-2d/points"]) == len(list((tmp_path / "frames" / "generic-2d").iterdir())) == 13
    assert len(msgs["/forest/trees"][0][1].markers) == 2 * len(run.tree_table)


def test_a_dead_writers_temporaries_are_removed_by_the_next_bag(tmp_path):
    import os
    import subprocess
    import sys

    from uasim.ros.bag import BagWriter, bag_output

    # A process that dies (SIGKILL) while writing leaves its temporaries behind.
    code = ("import os, signal; from uasim.ros.bag import bag_output\n"
            f"with bag_output({str(tmp_path / 'b.mcap')!r}) as where:\n"
            "    os.kill(os.getpid(), signal.SIGKILL)\n")
    subprocess.run([sys.executable, "-c", code], check=False)
    left = sorted(p.name for p in tmp_path.iterdir())
    assert len(left) == 2 and all(".uasim-tmp." in name for name in left)
    with bag_output(tmp_path / "b.mcap") as where, BagWriter(where) as bag:
        bag.topic("/clock", "rosgraph_msgs/msg/Clock")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["b.mcap"]
    assert os.path.getsize(tmp_path / "b.mcap") > 0
