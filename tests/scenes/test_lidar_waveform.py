"""The waveform echo model against closed forms: one echo per pulse on flat ground, echoes resolved by
the pulse length, edge echoes carrying the Gaussian beam's energy on each side, calibrated detection
range, and return numbers that describe the points the output holds."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import trimesh
from scipy.special import erfc

from uasim.frames import world_from_body
from uasim.scenes.lidar import Lidar, LidarConfig, detection_threshold
from uasim.scenes.materials import Material
from uasim.scenes.raycast import Scene, SceneMesh
from uasim.scenes.sensors import load_sensor

RNG = np.random.default_rng


def _wall(x_m, y0, y1, instance_id, reflectance, half_height_m=5.0) -> SceneMesh:
    """A vertical rectangle facing the sensor (normal -x) at x = x_m from y0 to y1: an edge with no side face."""
    z0, z1 = -half_height_m, half_height_m
    v = np.array([[x_m, y0, z0], [x_m, y1, z0], [x_m, y1, z1], [x_m, y0, z1]], float)
    return SceneMesh(v, [[0, 2, 1], [0, 3, 2]], instance_id, "building",
                     Material(f"m{instance_id}", (0.5, 0.5, 0.5), reflectance))


def _one_beam(**kw) -> LidarConfig:
    """Three pulses 0.001 deg apart around +x, one channel, exact (no noise, no threshold)."""
    base = dict(channels=1, vertical_fov_deg=(0.0, 0.0), horizontal_fov_deg=0.002, horizontal_resolution_deg=0.001,
                range_max_m=100.0, noise_stddev_m=0.0, min_return_intensity=0.0, returns="all", max_returns=4)
    return LidarConfig(**{**base, **kw})


def _axis_pulse(cfg: LidarConfig, scene: Scene) -> dict:
    """The points of the middle pulse (azimuth 0, the +x axis) of a scan at the origin."""
    lidar = Lidar(cfg)
    middle = np.unique(lidar.pattern()[1])[1]
    cloud = lidar.scan(scene, np.eye(4), rng=RNG(0))
    return {k: v[cloud.t_s == middle] for k, v in
            (("range_m", cloud.range_m), ("intensity", cloud.intensity), ("instance_id", cloud.instance_id),
             ("return_number", cloud.return_number), ("num_returns", cloud.num_returns))}


@pytest.fixture(scope="module")
def ground() -> Scene:
    plane = trimesh.Trimesh(vertices=[[-600, -600, 0], [600, -600, 0], [600, 600, 0], [-600, 600, 0]],
                            faces=[[0, 1, 2], [0, 2, 3]])
    return Scene.from_meshes([SceneMesh(plane.vertices, plane.faces, 1, "ground",
                                        Material("soil", (0.4, 0.3, 0.2), 0.3))])


@pytest.mark.parametrize("pulse_ns, subrays, height_m", [(6.0, 7, 3.0), (3.0, 7, 3.0), (6.0, 19, 10.0),
                                                         (1.0, 37, 2.0)])
def test_flat_ground_gives_one_echo_per_pulse_on_the_plane(ground, pulse_ns, subrays, height_m):
    cfg = dataclasses.replace(load_sensor("velodyne-vlp16"), noise_stddev_m=0.0, min_return_intensity=0.0,
                              returns="all", max_returns=4, pulse_length_ns=pulse_ns, subrays=subrays)
    cloud = Lidar(cfg).scan(ground, world_from_body(0.0, 0.0, height_m, 0.3), rng=RNG(0))
    assert len(cloud) >= 9000 and cloud.range_m.max() > 35.0  # grazing beams far out are in it
    assert (cloud.num_returns > 1).mean() < 0.01
    assert np.abs(cloud.xyz[:, 2]).max() < 0.01  # on the plane (noise off)


@pytest.mark.parametrize("pulse_ns", [2.0, 5.0])
def test_two_surfaces_are_two_echoes_only_beyond_the_resolvable_distance(pulse_ns):
    res_m = 0.299792458 * pulse_ns / 2.0  # the pulse's FWHM in range
    for gap_factor, echoes in ((2.0, 2), (0.6, 1)):
        gap = gap_factor * res_m
        # Half the footprint on a near wall (y > 0), half on a wall `gap` behind it, same reflectance.
        scene = Scene.from_meshes([_wall(10.0, 0.0, 5.0, 1, 0.5), _wall(10.0 + gap, -5.0, 5.0, 2, 0.5)])
        cfg = _one_beam(beam_divergence_mrad=3.0, subrays=61, pulse_length_ns=pulse_ns)
        pulse = _axis_pulse(cfg, scene)
        assert len(pulse["range_m"]) == echoes, (gap_factor, pulse)
        if echoes == 2:
            np.testing.assert_allclose(pulse["range_m"], [10.0, 10.0 + gap], atol=2e-3)
            assert pulse["instance_id"].tolist() == [1, 2]
        else:  # one echo between the two, at the energy-weighted mean range
            assert 10.0 < pulse["range_m"][0] < 10.0 + gap


@pytest.mark.parametrize("d", [-0.5, -0.2, 0.3, 0.6])
def test_edge_echoes_carry_the_gaussian_beams_energy_on_each_side(d):
    """A near wall covering y > d w of the footprint (w its 1/e^2 radius) in front of a far wall: the
    near echo holds the fraction 1/2 erfc(sqrt(2) d) of the pulse energy, the far echo the rest."""
    half_rad = 1.5e-3
    w = 10.0 * half_rad
    rho_near, rho_far = 0.5, 0.8
    scene = Scene.from_meshes([_wall(10.0, d * w, 5.0, 1, rho_near), _wall(20.0, -10.0, 10.0, 2, rho_far)])
    cfg = _one_beam(beam_divergence_mrad=2e3 * half_rad, subrays=217)
    pulse = _axis_pulse(cfg, scene)
    frac = 0.5 * erfc(math.sqrt(2.0) * d)
    assert pulse["instance_id"].tolist() == [1, 2]
    np.testing.assert_allclose(pulse["range_m"], [10.0, 20.0], atol=2e-3)
    near, far = pulse["intensity"] / [rho_near, rho_far * (10.0 / 20.0) ** 2]
    # 217 sub-rays sample the beam: their half-plane sums follow the closed form within 0.04
    assert abs(near - frac) < 0.04 and abs(far - (1.0 - frac)) < 0.04
    assert near + far == pytest.approx(1.0, abs=1e-5)  # no energy lost or made


@pytest.mark.parametrize("name", ["velodyne-vlp16", "ouster-os1-64", "livox-mid40", "hokuyo-utm-30lx"])
def test_a_target_at_the_rated_reflectance_is_detected_to_the_rated_range(name):
    preset = load_sensor(name)
    assert preset.rated_range_m, f"{name} has no rated detection range"
    assert preset.min_return_intensity == pytest.approx(
        detection_threshold(preset.rated_range_m[0], preset.rated_reflectance[0], preset.intensity_reference_range_m))
    for range_m, rho in zip(preset.rated_range_m, preset.rated_reflectance):
        got = []
        for factor in (0.98, 1.02):
            r = factor * range_m
            scene = Scene.from_meshes([_wall(r, -50.0, 50.0, 1, rho, half_height_m=50.0)])
            cfg = _one_beam(beam_divergence_mrad=preset.beam_divergence_mrad, subrays=preset.subrays,
                            min_return_intensity=preset.min_return_intensity, range_max_m=400.0,
                            pulse_length_ns=preset.pulse_length_ns)
            got.append(len(_axis_pulse(cfg, scene)["range_m"]))
        if range_m == preset.rated_range_m[0]:
            assert got == [1, 0], (name, range_m)  # the threshold's own pair: up to R and not beyond
        else:  # the data sheet's other pairs: the inverse-square model puts them within 15 % of R
            r_model = preset.intensity_reference_range_m * math.sqrt(rho / preset.min_return_intensity)
            assert abs(r_model / range_m - 1.0) < 0.15, (name, range_m, r_model)


@pytest.mark.parametrize("mode, max_returns, kept", [
    ("first", 2, [1]), ("last", 2, [3]), ("strongest", 2, [2]), ("all", 2, [1, 2]), ("all", 4, [1, 2, 3]),
])
def test_return_numbers_describe_the_points_kept(mode, max_returns, kept):
    """Three surfaces in one footprint (the middle one strongest): each mode's points are numbered
    among themselves, 1..n of n."""
    w = 10.0 * 1.5e-3
    scene = Scene.from_meshes([
        _wall(10.0, 0.5 * w, 5.0, 1, 0.2),  # a sliver of the footprint, weak
        _wall(13.0, -0.4 * w, 5.0, 2, 0.9),  # the middle of the beam, bright
        _wall(20.0, -10.0, 10.0, 3, 0.3),  # behind, what is left
    ])
    cfg = _one_beam(beam_divergence_mrad=3.0, subrays=61, returns=mode, max_returns=max_returns)
    pulse = _axis_pulse(cfg, scene)
    assert pulse["instance_id"].tolist() == kept
    n = len(kept)
    assert pulse["return_number"].tolist() == list(range(1, n + 1)) and pulse["num_returns"].tolist() == [n] * n


@pytest.mark.parametrize("key", ["helios_reflectance", "uasim_reflectance"])
def test_obj_mtl_reflectance_sets_the_echo_intensity(tmp_path, key):
    """A wall whose MTL gives its reflectance returns exactly that intensity at normal incidence within
    the reference range; a material without one keeps the class default."""
    from uasim.scenes.loading import load_scene
    from uasim.scenes.materials import default_material

    (tmp_path / "walls.mtl").write_text(f"newmtl grey\nKd 0.5 0.5 0.5\n{key} 0.37\n\nnewmtl plain\nKd 0.2 0.2 0.2\n")
    (tmp_path / "walls.obj").write_text(
        "mtllib walls.mtl\n"
        "o near\nv 5 -1 -1\nv 5 1 -1\nv 5 1 1\nv 5 -1 1\nusemtl grey\nf 1 3 2\nf 1 4 3\n"
        "o behind\nv -5 -1 -1\nv -5 1 -1\nv -5 1 1\nv -5 -1 1\nusemtl plain\nf 5 6 7\nf 5 7 8\n")
    scene = load_scene(tmp_path / "walls.obj")
    cfg = LidarConfig(channels=1, horizontal_fov_deg=360.0, horizontal_resolution_deg=90.0, range_max_m=30.0)
    cloud = Lidar(cfg).scan(scene, np.eye(4), rng=RNG(0))
    front = np.isclose(cloud.x, 5.0, atol=1e-4)
    back = np.isclose(cloud.x, -5.0, atol=1e-4)
    assert front.sum() == 1 and back.sum() == 1
    assert cloud.intensity[front][0] == pytest.approx(0.37, rel=1e-5)
    assert cloud.intensity[back][0] == pytest.approx(default_material(scene.class_names[cloud.class_id[back][0]])
                                                     .reflectance, rel=1e-5)


def test_bad_mtl_reflectance_is_named(tmp_path, run_cli):
    (tmp_path / "w.mtl").write_text("newmtl grey\nhelios_reflectance 1.7\n")
    (tmp_path / "w.obj").write_text("mtllib w.mtl\nv 5 -1 -1\nv 5 1 -1\nv 5 1 1\nusemtl grey\nf 1 2 3\n")
    r = run_cli("scene", "info", tmp_path / "w.obj")
    assert r.code == 2
    assert r.err.strip() == (f"uasim: error: cannot open scene '{tmp_path / 'w.obj'}': material 'grey' has "
                             "helios_reflectance '1.7'; it must be a number in [0, 1]")
