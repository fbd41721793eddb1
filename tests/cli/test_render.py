"""``uasim render`` and :func:`uasim.scenes.render.render`: files, frames, seeds, and bad input."""

from __future__ import annotations

import numpy as np
import pytest

from uasim.scenes.pointcloud_io import read_ply
from uasim.scenes.render import PoseTrack, parse_pose, render, trajectory_frames
from uasim.errors import InputError
from uasim.frames import world_from_body

ROOM_LO, ROOM_HI = np.array([-6.0, -4.0, -1.0]), np.array([10.0, 5.0, 3.0])


@pytest.fixture(scope="module")
def room_obj(tmp_path_factory):
    import trimesh

    box = trimesh.creation.box(extents=ROOM_HI - ROOM_LO)
    box.apply_translation((ROOM_LO + ROOM_HI) / 2)
    path = tmp_path_factory.mktemp("scene") / "room.obj"
    box.export(path)
    return path


@pytest.fixture
def noisy_sensor(tmp_path):
    path = tmp_path / "puck.toml"
    path.write_text('preset = "velodyne-vlp16"\nhorizontal_resolution_deg = 4.0\ndropout_rate = 0.05\n')
    return path


def box_exit_m(origin, dirs, lo, hi):
    with np.errstate(divide="ignore"):
        t = np.where(dirs > 0, (hi - origin) / dirs, np.where(dirs < 0, (lo - origin) / dirs, np.inf))
    return t.min(axis=1)


def test_single_pose_writes_every_format(run_cli, room_obj, tmp_path):
    import laspy

    out = tmp_path / "out"
    res = run_cli("render", room_obj, "--pose", "1,0.5,0.2,30", "--sensor", "generic-2d", "--format", "ply,kitti,las",
                  "-o", out)
    assert res.code == 0, res.err
    assert sorted(p.name for p in out.iterdir()) == ["generic-2d.bin", "generic-2d.las", "generic-2d.ply", "uasim-manifest.json"]
    cloud = read_ply(out / "generic-2d.ply")
    assert len(cloud) == 360
    origin = np.array([1.0, 0.5, 0.2])
    d = cloud.xyz - origin
    r = np.linalg.norm(d, axis=1)
    np.testing.assert_allclose(r, box_exit_m(origin, d / r[:, None], ROOM_LO, ROOM_HI), atol=1e-3)
    az0 = np.degrees(np.arctan2(d[cloud.t_s == 0, 1], d[cloud.t_s == 0, 0]))
    assert az0 == pytest.approx(30.0, abs=1e-4)  # yaw 30 deg: the first beam points there
    assert np.fromfile(out / "generic-2d.bin", "<f4").size == 4 * 360
    assert len(laspy.read(str(out / "generic-2d.las")).points) == 360
    assert "generic-2d.ply" in res.out


def test_sensor_frame(run_cli, room_obj, tmp_path):
    res = run_cli("render", room_obj, "--pose", "1,0.5,0.2,30,0,0", "--sensor", "generic-2d-5deg", "--frame", "sensor",
                  "-o", tmp_path)
    assert res.code == 0, res.err
    cloud = read_ply(tmp_path / "generic-2d-5deg.ply")
    assert cloud.frame == "sensor" and len(cloud) == 72
    np.testing.assert_allclose(cloud.z, 0.0, atol=1e-9)
    assert cloud.x[cloud.t_s == 0][0] > 0 and abs(cloud.y[cloud.t_s == 0][0]) < 1e-9


def test_same_seed_same_bytes(run_cli, room_obj, tmp_path, noisy_sensor):
    files = []
    for run, seed in (("a", 7), ("b", 7), ("c", 8)):
        res = run_cli("render", room_obj, "--pose", "0,0,0,0", "--sensor", noisy_sensor, "--seed", seed,
                      "--format", "ply,las", "-o", tmp_path / run)
        assert res.code == 0, res.err
        files.append(((tmp_path / run / "puck.ply").read_bytes(), (tmp_path / run / "puck.las").read_bytes()))
    assert files[0] == files[1]
    assert files[0][0] != files[2][0]


def test_sensor_rng_is_independent_of_the_other_sensors(room_obj, tmp_path, noisy_sensor):
    pose = world_from_body(0.0, 0.0, 0.0, 0.0)
    render(room_obj, poses=pose, times_s=[0.0], sensors=[noisy_sensor], out_dir=tmp_path / "alone", seed=3)
    render(room_obj, poses=pose, times_s=[0.0], sensors=[noisy_sensor, "generic-2d"], out_dir=tmp_path / "both", seed=3)
    assert (tmp_path / "alone" / "puck.ply").read_bytes() == (tmp_path / "both" / "puck.ply").read_bytes()


def test_trajectory_writes_one_scan_per_frame_taken_while_moving(room_obj, tmp_path):
    times = np.array([0.0, 0.1, 0.2])
    poses = world_from_body(np.array([-2.0, -1.0, 0.0]), 0.0, 0.0, np.radians([0.0, 9.0, 18.0]))
    ticks = []
    written = render(room_obj, poses=poses, times_s=times, sensors=["generic-2d"], out_dir=tmp_path,
                     progress=ticks.append)
    assert [p.name for p in written["generic-2d"]] == ["000000.ply", "000001.ply", "000002.ply"]
    assert sum(ticks) == 3
    track = PoseTrack(times, poses)
    for k in range(3):
        cloud = read_ply(tmp_path / "generic-2d" / f"{k:06d}.ply")
        assert len(cloud) == 360 and cloud.t0_s == pytest.approx(times[k])
        # every point lies where the sensor, at its own firing time, saw the wall
        p = track(times[k] + cloud.t_s)
        origin = p[:, :3, 3]
        d = cloud.xyz - origin
        r = np.linalg.norm(d, axis=1)
        np.testing.assert_allclose(r, box_exit_m(origin, d / r[:, None], ROOM_LO, ROOM_HI), atol=1e-3)
        heading = np.degrees(np.arctan2(p[:, 1, 0], p[:, 0, 0]))
        az = np.degrees(np.arctan2(d[:, 1], d[:, 0])) - heading
        np.testing.assert_allclose((az + 360.0) % 360.0, np.arange(360.0), atol=1e-4)


def test_pose_track_equals_scipy_slerp_and_linear_positions():
    from scipy.spatial.transform import Rotation, Slerp

    rng = np.random.default_rng(4)
    times = np.cumsum(rng.uniform(0.05, 1.0, 9))
    rot = Rotation.random(9, random_state=5)
    poses = np.tile(np.eye(4), (9, 1, 1))
    poses[:, :3, :3] = rot.as_matrix()
    poses[:, :3, 3] = rng.normal(0.0, 50.0, (9, 3))
    poses[4, :3, :3] = poses[3, :3, :3]  # a held attitude: the zero rotation between two samples
    track = PoseTrack(times, poses)
    t = np.concatenate([rng.uniform(times[0] - 1.0, times[-1] + 1.0, 5000), times])
    got = track(t)
    clipped = np.clip(t, times[0], times[-1])
    want = Slerp(times, Rotation.from_matrix(poses[:, :3, :3]))(clipped).as_matrix()
    np.testing.assert_allclose(got[:, :3, :3], want, atol=1e-12)
    for c in range(3):
        np.testing.assert_allclose(got[:, c, 3], np.interp(clipped, times, poses[:, c, 3]), atol=1e-9)
    np.testing.assert_allclose(track(times[2]), poses[2], atol=1e-12)
    assert track(t[:5000].reshape(50, 100, 1)).shape == (50, 100, 1, 4, 4)
    np.testing.assert_array_equal(PoseTrack(times[:1], poses[:1])(t[:3]), np.repeat(poses[:1], 3, axis=0))


def test_cli_trajectory_with_progress(run_cli, room_obj, tmp_path):
    pytest.importorskip("uasim.flightsim.trajectory")
    csv = tmp_path / "trajectory.csv"
    t = np.linspace(0.0, 1.0, 11)
    rows = np.stack([t, -2.0 + 3.0 * t, 0.2 * t, 0.5 + 0 * t, 0.3 * t, 0 * t, 0 * t], axis=1)
    header = "t_s,x_m,y_m,z_m,psi_rad,phi_rad,gamma_rad"
    np.savetxt(csv, rows, delimiter=",", header=header, comments="")
    res = run_cli("render", room_obj, "--trajectory", csv, "--rate", "4", "--sensor", "generic-2d-5deg", "-o",
                  tmp_path / "out")
    assert res.code == 0, res.err
    frames = sorted(p.name for p in (tmp_path / "out" / "generic-2d-5deg").iterdir())
    assert frames == [f"{k:06d}.ply" for k in range(5)]  # t = 0, 0.25, ..., 1.0 at 4 Hz
    assert "5 frames" in res.out


def test_trajectory_sampling_closed_form():
    traj = {"t_s": [0.0, 2.0], "x_m": [0.0, 10.0], "y_m": [0.0, 0.0], "z_m": [5.0, 7.0],
            "psi_rad": [3.0, -3.0]}  # the heading crosses +-pi: interpolate the short way
    times, poses = trajectory_frames(traj, 2.0)
    np.testing.assert_allclose(times, [0.0, 0.5, 1.0, 1.5, 2.0])
    np.testing.assert_allclose(poses[:, 0, 3], [0.0, 2.5, 5.0, 7.5, 10.0])
    np.testing.assert_allclose(poses[:, 2, 3], [5.0, 5.5, 6.0, 6.5, 7.0])
    psi_mid = np.arctan2(poses[2, 1, 0], poses[2, 0, 0])
    assert abs(abs(psi_mid) - np.pi) < 1e-9
    with pytest.raises(InputError, match="trajectory lacks the columns psi_rad"):
        trajectory_frames({k: v for k, v in traj.items() if k != "psi_rad"}, 2.0)
    with pytest.raises(InputError, match="t_s must increase strictly; row 1"):
        trajectory_frames({**traj, "t_s": [1.0, 1.0]}, 2.0)
    with pytest.raises(InputError, match="--rate must be > 0"):
        trajectory_frames(traj, 0.0)


def test_parse_pose():
    np.testing.assert_allclose(parse_pose("1, 2, 3, 90"), world_from_body(1, 2, 3, np.pi / 2))
    np.testing.assert_allclose(parse_pose("1,2,3,90,10,-5"),
                               world_from_body(1, 2, 3, np.pi / 2, np.radians(10), np.radians(-5)))
    for bad in ("a,b", "1,2,3", "1,2,3,4,5,6,7", "1,2,3,nan"):
        with pytest.raises(InputError, match=r"--pose must be X,Y,Z,YAW_DEG\[,PITCH_DEG,ROLL_DEG\] numbers, got "):
            parse_pose(bad)


def test_an_error_midway_leaves_nothing(room_obj, tmp_path):
    def boom(n):
        raise RuntimeError("interrupted")

    poses = world_from_body(np.zeros(3), 0.0, 0.0, 0.0)
    with pytest.raises(RuntimeError, match="interrupted"):
        render(room_obj, poses=poses, times_s=[0.0, 0.1, 0.2], sensors=["generic-2d"], out_dir=tmp_path / "out",
               progress=boom)
    assert list(tmp_path.iterdir()) == []


def test_camera_sensors_join_render(room_obj, tmp_path):
    pytest.importorskip("uasim.scenes.camera_io")
    from uasim.scenes.sensors import load_sensor

    (tmp_path / "cam.toml").write_text('type = "camera"\nwidth_px = 32\nheight_px = 24\nhfov_deg = 90\n')
    camera = load_sensor(tmp_path / "cam.toml")
    out = tmp_path / "out"
    written = render(room_obj, poses=world_from_body(0.0, 0.0, 0.0, 0.0), times_s=[0.0],
                     sensors=[camera, "generic-2d"], out_dir=out)
    assert written["cam"] == [out / "cam"] and (out / "cam" / "transforms.json").exists()
    assert (out / "generic-2d.ply").exists()


def one_line_error(res, pattern):
    import re

    assert res.code == 2, (res.out, res.err)
    lines = res.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("uasim: error: "), res.err
    assert re.search(pattern, lines[0]), lines[0]


@pytest.mark.parametrize(
    ("args", "pattern"),
    [
        (["--pose", "0,0,0,0", "--sensor", "foo"], "unknown sensor 'foo'; presets: "),
        (["--pose", "a,b", "--sensor", "generic-2d"],
         r"--pose must be X,Y,Z,YAW_DEG\[,PITCH_DEG,ROLL_DEG\] numbers, got 'a,b'"),
        (["--pose", "0,0,0,0", "--sensor", "generic-2d", "--format", "pcd"], "unknown --format 'pcd'"),
        (["--sensor", "generic-2d"], "give exactly one of --pose or --trajectory"),
        (["--pose", "0,0,0,0", "--sensor", "generic-2d", "--rate", "3"], "--rate applies to --trajectory only"),
        (["--pose", "0,0,0,0", "--sensor", "generic-2d", "--sensor", "generic-2d"], "two sensors are named 'generic-2d'"),
        (["--pose", "0,0,0,0", "--sensor", "generic-2d", "--seed", "-1"], r"--seed must be an integer with 0 <= --seed < 2\*\*63, got -1"),
    ],
)
def test_bad_arguments_one_line_exit_2_nothing_written(run_cli, room_obj, tmp_path, args, pattern):
    res = run_cli("render", room_obj, *args, "-o", tmp_path / "out")
    one_line_error(res, pattern)
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(
    ("text", "pattern"),
    [
        ('type = "lidar"\nhorizontal_resolution_deg = 0\n', "horizontal_resolution_deg must be > 0, got 0"),
        ('preset = "generic-2d"\nbeams = 3\n', "unknown key 'beams'"),
        ('preset = "no-such"\n', "unknown preset 'no-such'"),
    ],
)
def test_bad_sensor_file(run_cli, room_obj, tmp_path, text, pattern):
    (tmp_path / "s.toml").write_text(text)
    res = run_cli("render", room_obj, "--pose", "0,0,0,0", "--sensor", tmp_path / "s.toml", "-o", tmp_path / "out")
    one_line_error(res, pattern)
    assert not (tmp_path / "out").exists()


def test_bad_scenes(run_cli, tmp_path):
    (tmp_path / "corrupt.usda").write_text("#usda 1.0\n( this is not usd\n")
    (tmp_path / "empty.obj").write_text("# nothing\n")
    for scene, pattern in ((tmp_path / "missing.usda", "does not exist"),
                           (tmp_path / "corrupt.usda", "cannot open scene .*corrupt.usda"),
                           (tmp_path / "empty.obj", "has no geometry")):
        res = run_cli("render", scene, "--pose", "0,0,0,0", "--sensor", "generic-2d", "-o", tmp_path / "out")
        one_line_error(res, pattern)
        assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(
    ("text", "pattern"),
    [
        ("t_s,x_m,y_m,z_m\n0,0,0,0\n1,1,0,0\n", "lacks column 'psi_rad'"),
        ("t_s,x_m,y_m,z_m,psi_rad\n0,0,0,0,0\n0,1,0,0,0\n", "time must strictly increase"),
    ],
)
def test_bad_trajectory_files(run_cli, room_obj, tmp_path, text, pattern):
    pytest.importorskip("uasim.flightsim.trajectory")
    (tmp_path / "t.csv").write_text(text)
    res = run_cli("render", room_obj, "--trajectory", tmp_path / "t.csv", "--rate", "2", "--sensor", "generic-2d",
                  "-o", tmp_path / "out")
    one_line_error(res, pattern)
    assert not (tmp_path / "out").exists()
    res = run_cli("render", room_obj, "--trajectory", tmp_path / "t.csv", "--sensor", "generic-2d", "-o", tmp_path / "out")
    one_line_error(res, "--trajectory needs --rate HZ")


def test_trajectory_with_bad_sensor_is_one_line_even_with_a_progress_bar(run_cli, tmp_path):
    traj = tmp_path / "trajectory.csv"
    traj.write_text("t_s,x_m,y_m,z_m,psi_rad\n0,0,0,5,0\n1,1,0,5,0\n2,2,0,5,0\n")
    scene = tmp_path / "empty.usda"
    scene.write_text('#usda 1.0\n(\n upAxis = "Z"\n metersPerUnit = 1\n)\ndef Mesh "Ground" {\n'
                     ' int[] faceVertexCounts = [3]\n int[] faceVertexIndices = [0, 1, 2]\n'
                     ' point3f[] points = [(-9, -9, 0), (9, -9, 0), (0, 9, 0)]\n}\n')
    r = run_cli("render", scene, "--trajectory", traj, "--rate", "2", "--sensor", "nope", "-o", tmp_path / "out")
    assert r.code == 2
    assert len(r.err.strip().splitlines()) == 1 and "unknown sensor 'nope'" in r.err
    assert not (tmp_path / "out").exists()
