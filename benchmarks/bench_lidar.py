"""LIDAR benchmarks in a 1,000-tree forest (forestgen, 0.01 trees/m^2, sensor at 3 m near the centre).

- ``lidar_pipeline_vs_raw``: whole-pipeline rate (pattern, pose, casting, echoes, intensity, noise,
  packing into a PointCloud) divided by raw Open3D ``cast_rays`` rays/s on the same rays (the very
  float32 array and Open3D scene the scan's cast used, recorded during a scan, same nthreads), i.e.
  the median over repeats of ``raw cast time / scan time``, each pair run back to back. The VLP-16
  preset as shipped (3 mrad divergence, 7 sub-rays: the target, >= 0.85), and for information the
  same LIDAR with divergence off (one ray per pulse: a cast 7 times smaller against the same
  per-point work of noise and packing, so a lower ratio).
- ``lidar_trajectory_vs_fixed``: a VLP-16 scan along a trajectory (18 m/s and turning at 20 deg/s,
  the pose interpolated at each firing time by ``PoseTrack``, as ``uasim render --trajectory`` does)
  over the same scan held at a fixed pose: the median over repeats of the paired time ratio
  (target <= 1.2).
- ``render_trajectory_vs_raw``: the whole ``uasim render --trajectory`` command (a fresh process:
  start-up, imports, loading a 300-tree forest, writing PLY) for 101 VLP-16 scans with divergence off
  (10 s at 10 Hz, a static trajectory, as the reference comparison with HELIOS++'s single-ray survey
  was run), against 101 raw ``cast_rays`` of the same rays on the same Open3D scene: raw total /
  whole command, with the per-scan wall time.
- ``render_trajectory_vs_helios`` (value: HELIOS++ time / uasim time, target >= 5): the same whole
  command against HELIOS++'s whole run of the same survey, both as a user runs them, each a fresh
  process from start-up to points on disk. Runs only when ``HELIOS_BIN`` (the ``helios++`` binary) and
  ``HELIOS_ASSETS`` (its ``python/pyhelios/data`` folder, holding ``scanners_tls.xml``) are set;
  otherwise the row is ``skipped`` and says so. How the comparison is made:

  - Scene: the 300-tree forest above (USD) flattened to one OBJ + MTL (every tree at full detail, world
    metres, Z up; one material per class, ground / trunk / crown, with the USD material's reflectance
    as ``helios_reflectance``). Both tools read this same OBJ; it is written to a temporary folder.
  - uasim: ``uasim render forest300.obj --trajectory static.csv --rate 10 --sensor vlp16.toml --quiet
    -o scans`` with the VLP-16 preset and ``beam_divergence_mrad = 0`` (noise as shipped), the
    trajectory held for 10 s at the pose in the open at yaw 90 deg: 101 scans (t = 0, 0.1, ..., 10 s),
    written as PLY.
  - HELIOS++: ``helios++ survey.xml --assets $HELIOS_ASSETS --output OUT --nthreads 2 --rebuildScene
    --noSceneWriting --seed 42`` (its default xyz output). The survey uses HELIOS++'s own VLP-16
    (``scanners_tls.xml#vlp16``) copied with ``beamSampleQuality="1"`` (one ray per pulse) and
    ``accuracy_m="0"``, on a static platform with its mount at the same point; pulse rate and head
    rotation come from uasim's preset (18,000 firings/s of the 16 channels, 3600 deg/s: 0.2 deg
    columns at 10 Hz) for 101 revolutions (36,360 deg), so both fire the same 101 x 28,800 rays.
    HELIOS++'s head starts at +y, as uasim's scan does at yaw 90 deg. (The two settings go in the
    scanner copy because HELIOS++ 2.0 applies a survey's ``<FWFSettings>`` and ``<detectorSettings>``
    to the first channel of a multi-channel scanner only: the other 15 keep 19 sub-rays.)
  - Agreement first, outside the timing: uasim once more with noise and the detection threshold off
    (``min_return_intensity = 0``; the preset's threshold drops weak far ground that HELIOS++'s
    detector keeps), against the HELIOS++ run, revolution by revolution: the points per scan of
    each (``check_uasim_points_per_scan``, ``helios_points_per_scan``) and the share of each tool's
    points with one of the other's within 1 mm (nearest neighbour, both ways).
  - Timing: five pairs of whole runs, uasim then HELIOS++, back to back, each into a fresh output
    folder; the value is the median of the per-pair ratios, with each tool's median and every run's
    time and the 1-minute load average before the first pair and after each.
- ``lidar_points_per_s``: returned points per second of scan time for the VLP-16 and the paper's
  2-D scanner at 1 and 5 degrees.

Raw and pipeline runs are interleaved and the medians of repeats reported, because the machines
are shared and noisy.
"""

from __future__ import annotations

import dataclasses
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

TREES = 1_000
DENSITY_PER_M2 = 0.01
REPEATS = 15
HEIGHT_M = 3.0


def _forest_scene(tmp: Path):
    from uasim.forestgen import ForestConfig, generate_forest, write_usd
    from uasim.scenes.loading import load_scene

    side = math.sqrt(TREES / DENSITY_PER_M2)
    forest = generate_forest(ForestConfig(size_m=(side, side), density_per_m2=DENSITY_PER_M2, seed=1))
    path = write_usd(forest, tmp / "forest.usdc")
    return load_scene(path)


def _pose_in_the_open(scene):
    """A pose near the centre at HEIGHT_M, at least 1.5 m from any surface."""
    from uasim.frames import world_from_body

    rng = np.random.default_rng(0)
    xy = rng.uniform(-10.0, 10.0, (64, 2))
    pts = np.column_stack([xy, np.full(len(xy), HEIGHT_M)])
    clear = scene.clearance_m(pts)
    best = int(np.argmax(clear >= 1.5)) if (clear >= 1.5).any() else int(np.argmax(clear))
    return world_from_body(*pts[best], 0.3)


def _recorded_cast(scene, lidar, pose):
    """The float32 rays one scan hands Open3D and the Open3D scene it casts them on (recorded)."""
    calls = []
    cast = scene.cast_unit_rays

    def recording(rays, **kw):
        out = cast(rays, **kw)
        assert kw.get("raw_frame") or not scene.raw_offset_m.any()
        calls.append((scene._active.scene, np.ascontiguousarray(rays)))
        return out

    scene.cast_unit_rays = recording
    try:
        lidar.scan(scene, pose, rng=np.random.default_rng(0))
    finally:
        del scene.cast_unit_rays
    (o3d_scene, rays), = calls  # one cast per scan
    return o3d_scene, rays


def _time_lidar(scene, config, pose, repeats=REPEATS) -> dict:
    from uasim.scenes._open3d import o3d
    from uasim.scenes.lidar import Lidar

    lidar = Lidar(config)
    lidar.scan(scene, pose, rng=np.random.default_rng(0))  # warm: pattern cache, tiles, Open3D scene
    raw_scene, rays = _recorded_cast(scene, lidar, pose)
    raw_rays = o3d.core.Tensor.from_numpy(rays)
    raw_scene.cast_rays(raw_rays, nthreads=scene.nthreads)
    t_raw, t_pipe, points = [], [], 0
    for k in range(repeats):
        t0 = time.perf_counter()
        raw_scene.cast_rays(raw_rays, nthreads=scene.nthreads)
        t1 = time.perf_counter()
        cloud = lidar.scan(scene, pose, rng=np.random.default_rng(k))
        t2 = time.perf_counter()
        t_raw.append(t1 - t0)
        t_pipe.append(t2 - t1)
        points = len(cloud)
    ratios = np.array(t_raw) / np.array(t_pipe)  # paired: each repeat's raw cast and scan run back to back
    return {"rays": len(rays), "points": points, "raw_s": float(np.median(t_raw)), "pipe_s": float(np.median(t_pipe)),
            "ratio": float(np.median(ratios))}


def _time_moving(scene, config, pose, repeats=REPEATS) -> dict:
    from uasim.frames import world_from_body
    from uasim.scenes.lidar import Lidar
    from uasim.scenes.render import PoseTrack

    scan_s = 1.0 / config.rate_hz
    end = pose @ world_from_body(18.0 * scan_s, 0.0, 0.0, np.radians(20.0) * scan_s)
    track = PoseTrack(np.array([0.0, scan_s]), np.stack([pose, end]))
    lidar = Lidar(config)
    for _ in range(2):  # warm both paths
        lidar.scan(scene, pose, rng=np.random.default_rng(0))
        lidar.scan(scene, track, rng=np.random.default_rng(0))
    t_fixed, t_moving = [], []
    for k in range(repeats):
        t0 = time.perf_counter()
        lidar.scan(scene, pose, rng=np.random.default_rng(k))
        t1 = time.perf_counter()
        lidar.scan(scene, track, rng=np.random.default_rng(k))
        t2 = time.perf_counter()
        t_fixed.append(t1 - t0)
        t_moving.append(t2 - t1)
    ratios = np.array(t_moving) / np.array(t_fixed)
    return {"ratio": float(np.median(ratios)), "fixed_s": float(np.median(t_fixed)),
            "moving_s": float(np.median(t_moving))}


def _forest300(tmp: Path):
    """The 300-tree forest of the whole-command rows (USD), and a pose in the open at HEIGHT_M in it."""
    from uasim.forestgen import ForestConfig, generate_forest, write_usd
    from uasim.scenes.loading import load_scene

    side = math.sqrt(300 / DENSITY_PER_M2)
    forest = write_usd(generate_forest(ForestConfig(size_m=(side, side), density_per_m2=DENSITY_PER_M2, seed=2)),
                       tmp / "forest300.usdc")
    scene = load_scene(forest)
    return forest, scene, _pose_in_the_open(scene)


def _render_command(tmp: Path, scene_path: Path, xyz, yaw_rad: float, out: Path,
                    sensor_toml: str = 'preset = "velodyne-vlp16"\nbeam_divergence_mrad = 0.0\n',
                    sensor_name: str = "vlp16-single-ray") -> tuple[list[str], Path]:
    """``uasim render SCENE --trajectory`` for 10 s at 10 Hz (101 scans) held at ``xyz`` (m), ``yaw_rad``,
    with the sensor ``sensor_toml`` (by default the VLP-16 with divergence off), and the folder its
    scans land in. The trajectory and sensor files are written to ``tmp``."""
    t = np.linspace(0.0, 10.0, 11)
    rows = np.column_stack([t, *(np.full_like(t, v) for v in (*xyz, yaw_rad))])
    trajectory = tmp / f"static-{out.name}.csv"
    np.savetxt(trajectory, rows, delimiter=",", header="t_s,x_m,y_m,z_m,psi_rad", comments="")
    sensor = tmp / f"{sensor_name}.toml"
    sensor.write_text(sensor_toml)
    cmd = [sys.executable, "-m", "uasim.cli.main", "render", str(scene_path), "--trajectory", str(trajectory),
           "--rate", "10", "--sensor", str(sensor), "--quiet", "-o", str(out)]
    return cmd, out / sensor_name


def _time_render_command(tmp: Path) -> dict:
    """The whole ``uasim render --trajectory`` of 101 VLP-16 scans (divergence off) in a 300-tree forest."""
    from uasim.scenes._open3d import o3d
    from uasim.scenes.lidar import Lidar
    from uasim.scenes.sensors import load_sensor

    forest, scene, pose = _forest300(tmp)
    cmd, frames = _render_command(tmp, forest, pose[:3, 3], math.atan2(pose[1, 0], pose[0, 0]), tmp / "scans")
    walls = []
    for _ in range(3):
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, capture_output=True)
        walls.append(time.perf_counter() - t0)
    cfg = dataclasses.replace(load_sensor("velodyne-vlp16"), beam_divergence_mrad=0.0)
    raw_scene, rays = _recorded_cast(scene, Lidar(cfg), pose)
    raw_rays = o3d.core.Tensor.from_numpy(rays)
    raw_scene.cast_rays(raw_rays, nthreads=scene.nthreads)
    t0 = time.perf_counter()
    for _ in range(101):
        raw_scene.cast_rays(raw_rays, nthreads=scene.nthreads)
    raw_s = time.perf_counter() - t0
    whole = float(np.median(walls))
    return {"whole_s": whole, "raw_s": raw_s, "scans": len(list(frames.iterdir()))}


# The OBJ both tools read: each class of the USD forest becomes one MTL material named for it (uasim
# takes an OBJ node's class from the name trimesh gives it, the material's), with the USD material's
# 905 nm reflectance as ``helios_reflectance``, which both tools read.
_OBJ_CLASS = {"Terrain": "ground", "Trunk": "trunk", "Crown": "crown"}


def _usd_to_obj(usd_path: Path, obj_path: Path) -> int:
    """Flatten a forestgen USD forest into one OBJ + MTL in world metres (Z up), every tree at full
    detail (USD's own instance transforms); returns the triangle count."""
    from pxr import Usd, UsdGeom, UsdShade

    stage = Usd.Stage.Open(str(usd_path))
    groups: dict[str, tuple[float, list, list]] = {}  # class -> (reflectance, vertex blocks, face blocks)

    def add(prim, vertices, faces):
        mat = UsdShade.MaterialBindingAPI(prim).ComputeBoundMaterial()[0]
        refl = float(mat.GetPrim().GetAttribute("uasim:lidarReflectance").Get())
        group = groups.setdefault(_OBJ_CLASS[prim.GetName()], (refl, [], []))
        assert group[0] == refl, prim.GetPath()  # one species: one bark and one foliage material
        group[1].append(vertices)
        group[2].append(faces)

    def triangles(prim):
        mesh = UsdGeom.Mesh(prim)
        assert (np.asarray(mesh.GetFaceVertexCountsAttr().Get()) == 3).all(), prim.GetPath()
        return (np.asarray(mesh.GetPointsAttr().Get(), np.float64),
                np.asarray(mesh.GetFaceVertexIndicesAttr().Get(), np.int64).reshape(-1, 3))

    terrain = stage.GetPrimAtPath("/World/Terrain")
    add(terrain, *triangles(terrain))
    instancer = UsdGeom.PointInstancer(stage.GetPrimAtPath("/World/Forest"))
    now = Usd.TimeCode.Default()
    xforms = np.asarray(instancer.ComputeInstanceTransformsAtTime(now, now), np.float64)  # row vectors: p @ M
    proto_index = np.asarray(instancer.GetProtoIndicesAttr().Get())
    for k, target in enumerate(instancer.GetPrototypesRel().GetTargets()):
        mats = xforms[proto_index == k]
        for child in stage.GetPrimAtPath(target).GetChildren():  # Trunk, Crown of the "full" variant
            local, faces = triangles(child)
            world = local @ mats[:, :3, :3] + mats[:, None, 3, :3]
            add(child, world.reshape(-1, 3), (faces + len(local) * np.arange(len(mats))[:, None, None]).reshape(-1, 3))

    obj, mtl, base = [f"mtllib {obj_path.stem}.mtl"], [], 1
    for name, (refl, vertex_blocks, face_blocks) in groups.items():
        vertices, faces = np.concatenate(vertex_blocks), np.concatenate(face_blocks) + base
        mtl += [f"newmtl {name}", "Kd 0.5 0.5 0.5", f"helios_reflectance {refl:.6g}", ""]
        obj += [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in vertices.tolist()]
        obj += [f"o {name}", f"usemtl {name}"] + [f"f {a} {b} {c}" for a, b, c in faces.tolist()]
        base += len(vertices)
    obj_path.with_suffix(".mtl").write_text("\n".join(mtl))
    obj_path.write_text("\n".join(obj) + "\n")
    return int(sum(len(f) for _, _, blocks in groups.values() for f in blocks))


def _helios_scanner(tmp: Path, assets: Path) -> Path:
    """HELIOS++'s VLP-16 (``scanners_tls.xml#vlp16`` in ``assets``) copied with ``beamSampleQuality`` 1
    (one ray per pulse) and ``accuracy_m`` 0 (no range noise). These go in the scanner definition:
    HELIOS++ 2.0 applies a survey's ``<FWFSettings>`` and ``<detectorSettings>`` to the first of a
    multi-channel scanner's channels only."""
    import xml.etree.ElementTree as ET

    (vlp16,) = [e for e in ET.parse(assets / "scanners_tls.xml").getroot().iter("scanner") if e.get("id") == "vlp16"]
    vlp16.set("accuracy_m", "0")
    for fwf in vlp16.iter("FWFSettings"):
        fwf.set("beamSampleQuality", "1")
    doc = ET.Element("document")
    doc.append(vlp16)
    path = tmp / "helios_scanners.xml"
    ET.ElementTree(doc).write(path, encoding="UTF-8", xml_declaration=True)
    return path


def _helios_survey(tmp: Path, obj: Path, xyz, assets: Path, scans: int) -> Path:
    """A HELIOS++ survey of ``obj``: its VLP-16 single-ray and noise-free (:func:`_helios_scanner`) on a
    static platform at ``xyz`` (m, the scanner mount at the platform's origin), head rotation and pulse
    rate from uasim's VLP-16 preset, ``scans`` revolutions."""
    from uasim.scenes.sensors import load_sensor

    vlp = load_sensor("velodyne-vlp16")
    head_deg_per_s = 360.0 * vlp.rate_hz
    pulse_hz = head_deg_per_s / vlp.horizontal_resolution_deg  # one firing of all 16 channels per column
    (tmp / "helios_scene.xml").write_text(f"""<?xml version="1.0" encoding="UTF-8"?>
<document>
  <scene id="forest" name="forest">
    <part>
      <filter type="objloader">
        <param type="string" key="filepath" value="{obj}"/>
        <param type="string" key="up" value="z"/>
      </filter>
    </part>
  </scene>
</document>
""")
    (tmp / "helios_platform.xml").write_text("""<?xml version="1.0" encoding="UTF-8"?>
<document>
  <platform id="static" name="Static mount" type="static"><scannerMount x="0" y="0" z="0"/></platform>
</document>
""")
    survey = tmp / "helios_survey.xml"
    survey.write_text(f"""<?xml version="1.0" encoding="UTF-8"?>
<document>
  <scannerSettings id="vlp16" active="true" pulseFreq_hz="{pulse_hz:g}" scanFreq_hz="0"/>
  <survey name="static_vlp16" scene="{tmp / 'helios_scene.xml'}#forest"
          platform="{tmp / 'helios_platform.xml'}#static" scanner="{_helios_scanner(tmp, assets)}#vlp16">
    <leg>
      <platformSettings x="{xyz[0]:.6f}" y="{xyz[1]:.6f}" z="{xyz[2]:.6f}"/>
      <scannerSettings template="vlp16" headRotatePerSec_deg="{head_deg_per_s:g}" headRotateStart_deg="0"
                       headRotateStop_deg="{360.0 * scans:g}"/>
    </leg>
  </survey>
</document>
""")
    return survey


def _helios_points(out: Path, firings_per_revolution: int) -> tuple[np.ndarray, np.ndarray]:
    """The points (N, 3) of the one survey run written under ``out`` and each point's revolution (0, 1, ...),
    from its firing: HELIOS++'s xyz ``fullwaveIndex`` counts the firings of all channels together from 1."""
    (path,) = out.rglob("leg000_points.xyz")
    table = np.loadtxt(path, usecols=(0, 1, 2, 7), ndmin=2)  # x y z ... fullwaveIndex
    return table[:, :3], (table[:, 3].astype(np.int64) - 1) // firings_per_revolution


def _time_vs_helios(tmp: Path, helios: str, assets: Path, pairs: int = 5) -> dict:
    """Whole ``uasim render --trajectory`` against HELIOS++'s whole survey, on one OBJ, interleaved."""
    import shutil

    from scipy.spatial import cKDTree

    from uasim.scenes.pointcloud_io import read_ply
    from uasim.scenes.sensors import load_sensor

    usd, _, pose = _forest300(tmp)
    obj = tmp / "forest300.obj"
    triangles = _usd_to_obj(usd, obj)
    xyz = pose[:3, 3]
    scans = 101  # t = 0, 0.1, ..., 10 s
    survey = _helios_survey(tmp, obj, xyz, assets, scans)
    helios_cmd = [helios, str(survey), "--assets", str(assets), "--output", str(tmp / "helios"), "--nthreads", "2",
                  "--rebuildScene", "--noSceneWriting", "--seed", "42"]
    yaw = math.pi / 2  # HELIOS++'s rotating head starts at +y: uasim's body x north fires the same rays
    uasim_cmd, frames = _render_command(tmp, obj, xyz, yaw, tmp / "scans")
    exact_cmd, exact_frames = _render_command(tmp, obj, xyz, yaw, tmp / "exact", sensor_name="vlp16-exact",
                                              sensor_toml='preset = "velodyne-vlp16"\nbeam_divergence_mrad = 0.0\n'
                                                          "noise_stddev_m = 0.0\nmin_return_intensity = 0.0\n")

    # Agreement, outside the timing: uasim with noise and the detection threshold off against HELIOS++
    # (accuracy 0), revolution by revolution, nearest neighbours both ways.
    subprocess.run(exact_cmd, check=True, capture_output=True)  # also compiles uasim's kernels on a cold cache
    subprocess.run(helios_cmd, check=True, capture_output=True)
    vlp = load_sensor("velodyne-vlp16")
    h_xyz, h_scan = _helios_points(tmp / "helios", round(vlp.horizontal_fov_deg / vlp.horizontal_resolution_deg))
    u_to_h, h_to_u, counts = [], [], []
    for k in range(scans):
        ours, theirs = read_ply(exact_frames / f"{k:06d}.ply").xyz, h_xyz[h_scan == k]
        u_to_h.append(cKDTree(theirs).query(ours)[0])
        h_to_u.append(cKDTree(ours).query(theirs)[0])
        counts.append((len(ours), len(theirs)))
    u_to_h, h_to_u, counts = np.concatenate(u_to_h), np.concatenate(h_to_u), np.array(counts)

    walls = {"uasim": [], "helios": []}
    load = [os.getloadavg()[0]]
    for _ in range(pairs):
        for name, cmd, out in (("uasim", uasim_cmd, tmp / "scans"), ("helios", helios_cmd, tmp / "helios")):
            shutil.rmtree(out, ignore_errors=True)  # each run writes a fresh folder, as a first run does
            t0 = time.perf_counter()
            subprocess.run(cmd, check=True, capture_output=True)
            walls[name].append(time.perf_counter() - t0)
        load.append(os.getloadavg()[0])
    ratios = np.array(walls["helios"]) / np.array(walls["uasim"])
    return {
        "ratio": float(np.median(ratios)), "uasim_s": float(np.median(walls["uasim"])),
        "helios_s": float(np.median(walls["helios"])), "pairs": pairs,
        "uasim_runs_s": [round(x, 2) for x in walls["uasim"]], "helios_runs_s": [round(x, 2) for x in walls["helios"]],
        "triangles": triangles,
        "scans": len(list(frames.glob("*.ply"))),
        "helios_revolutions": int(h_scan.max()) + 1,
        "uasim_points_per_scan": len(read_ply(frames / "000000.ply").xyz),  # as timed: the preset's threshold
        "helios_points_per_scan": int(np.median(counts[:, 1])),
        "check_uasim_points_per_scan": int(np.median(counts[:, 0])),  # noise and threshold off
        "check_uasim_points_within_1mm_of_helios": float(np.mean(u_to_h < 1e-3)),
        "check_helios_points_within_1mm_of_uasim": float(np.mean(h_to_u < 1e-3)),
        "check_nn_median_m": float(np.median(u_to_h)),
        "load_1min": [round(x, 2) for x in load],
    }


def run() -> list[dict]:
    from uasim.scenes.sensors import load_sensor

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        scene = _forest_scene(Path(tmp))
        pose = _pose_in_the_open(scene)
        vlp = load_sensor("velodyne-vlp16")
        cases = {
            "velodyne-vlp16": vlp,
            "velodyne-vlp16 (divergence off)": dataclasses.replace(vlp, beam_divergence_mrad=0.0),
            "generic-2d": load_sensor("generic-2d"),
            "generic-2d-5deg": load_sensor("generic-2d-5deg"),
        }
        results = {name: _time_lidar(scene, cfg, pose) for name, cfg in cases.items()}
        moving = _time_moving(scene, vlp, pose)
        command = _time_render_command(Path(tmp))
        helios, assets = os.environ.get("HELIOS_BIN"), os.environ.get("HELIOS_ASSETS")
        if helios and assets:
            (Path(tmp) / "vs-helios").mkdir()
            versus = _time_vs_helios(Path(tmp) / "vs-helios", helios, Path(assets))
    if helios and assets:
        rows.append({"name": "render_trajectory_vs_helios", "sensor": "velodyne-vlp16 (divergence off)",
                     "value": versus.pop("ratio"), "unit": "x", "target": ">= 5", "trees": 300, **versus})
    else:
        rows.append({"name": "render_trajectory_vs_helios", "value": None, "unit": "x", "target": ">= 5",
                     "skipped": "HELIOS++ not given: set HELIOS_BIN to the helios++ binary and HELIOS_ASSETS to "
                                "its python/pyhelios/data folder"})
    rows.append({"name": "render_trajectory_vs_raw", "sensor": "velodyne-vlp16 (divergence off)",
                 "value": command["raw_s"] / command["whole_s"], "unit": "ratio", "scans": command["scans"],
                 "whole_command_s": command["whole_s"], "per_scan_s": command["whole_s"] / command["scans"],
                 "raw_casts_s": command["raw_s"], "trees": 300})
    rows.append({"name": "lidar_trajectory_vs_fixed", "sensor": "velodyne-vlp16", "value": moving["ratio"],
                 "unit": "ratio", "target": "<= 1.2", "fixed_scan_s": moving["fixed_s"],
                 "trajectory_scan_s": moving["moving_s"], "trees": TREES})
    for name, target in (("velodyne-vlp16", ">= 0.85"), ("velodyne-vlp16 (divergence off)", None)):
        r = results[name]
        rows.append({
            "name": "lidar_pipeline_vs_raw", "sensor": name, "value": r["ratio"], "unit": "ratio",
            "target": target, "rays": r["rays"], "raw_cast_s": r["raw_s"], "pipeline_s": r["pipe_s"],
            "trees": TREES,
        })
    for name in ("velodyne-vlp16", "generic-2d", "generic-2d-5deg"):
        r = results[name]
        rows.append({
            "name": "lidar_points_per_s", "sensor": name, "value": r["points"] / r["pipe_s"], "unit": "points/s",
            "points_per_scan": r["points"], "rays_per_scan": r["rays"], "scan_s": r["pipe_s"], "trees": TREES,
        })
    return rows


if __name__ == "__main__":
    import json

    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    for row in run():
        print(json.dumps(row))
