"""Baked texture maps and the Preetham sky: PNG bytes, closed forms, and how the USD file refers to them."""

import math

import cv2
import numpy as np
import pytest
from pxr import Sdf, Usd, UsdLux, UsdShade

from uasim.forestgen import sky
from uasim.forestgen.forest import ForestConfig, generate_forest
from uasim.forestgen.textures import bake_maps, png_bytes
from uasim.forestgen.usd import write_usd


@pytest.mark.parametrize("shape", [(5, 7), (4, 3, 3)])
def test_png_decodes_to_the_pixels_and_repeats_its_bytes(tmp_path, shape):
    img = np.random.default_rng(0).integers(0, 256, shape, dtype=np.uint8)
    data = png_bytes(img)
    assert data == png_bytes(img.copy())
    got = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    np.testing.assert_array_equal(got if img.ndim == 2 else got[:, :, ::-1], img)


def test_normal_maps_are_unit_and_face_out():
    for kind in ("bark", "foliage", "ground"):
        n = bake_maps(kind, (0.2, 0.2, 0.2))["normal"].astype(float) / 255.0 * 2.0 - 1.0
        length = np.linalg.norm(n, axis=-1)
        assert np.all(np.abs(length - 1.0) < 0.02), kind
        assert n[..., 2].min() > 0.3, kind


def test_preetham_zenith_is_the_papers_zenith_luminance():
    # Preetham et al. (1999) Eq. A.3: Y_z = (4.0453 T - 4.9710) tan(chi) - 0.2155 T + 2.4192 kcd/m^2.
    t, theta_s = 3.0, math.radians(40.0)
    s = np.array([math.sin(theta_s), 0.0, math.cos(theta_s)])
    chi = (4.0 / 9.0 - t / 120.0) * (math.pi - 2.0 * theta_s)
    want = 1000.0 * ((4.0453 * t - 4.9710) * math.tan(chi) - 0.2155 * t + 2.4192)
    xyY = sky.preetham_xyY(np.array([[0.0, 0.0, 1.0]]), s, t)
    assert xyY[0, 2] == pytest.approx(want, rel=1e-12)
    # A clear sky is blue overhead (x, y below the white point's 0.3127, 0.3290) and brightest by the sun.
    assert xyY[0, 0] < 0.3127 and xyY[0, 1] < 0.3290
    rgb = sky.xyz_to_linear_srgb(xyY)
    assert rgb[0, 2] > rgb[0, 1] > rgb[0, 0]
    d = s + [0.0, 0.05, 0.0]
    near_sun = sky.preetham_xyY((d / np.linalg.norm(d))[None, :], s, t)
    assert near_sun[0, 2] > 3 * xyY[0, 2]


def test_sky_map_is_symmetric_about_the_suns_azimuth():
    m, scale, sky_h = sky.bake_sky(sky.sun_direction_w(0.0, 30.0), width_px=64, height_px=32)
    # Azimuth 0 (the sun) sits between columns 31 and 32; azimuth a and -a mirror about it.
    np.testing.assert_allclose(m[:16, :32], m[:16, 32:][:, ::-1], rtol=1e-9, atol=1e-12)
    assert scale > 0 and 0.05 < sky_h / (sky.SUN_ILLUMINANCE_UNITS * 0.5) < 0.6  # diffuse / direct, clear sky


def test_usd_materials_read_the_maps_beside_the_file(tmp_path):
    forest = generate_forest(ForestConfig(size_m=(60.0, 60.0), density_per_m2=0.003, species=("broadleaf",), seed=2))
    path = write_usd(forest, tmp_path / "f.usda")
    stage = Usd.Stage.Open(str(path))
    for name, maps in (("Ground", 2), ("Bark_broadleaf", 2), ("Foliage_broadleaf", 2)):
        mat = UsdShade.Material(stage.GetPrimAtPath(f"/World/Looks/{name}"))
        surface = mat.ComputeSurfaceSource()[0]
        files = []
        for input_name in ("diffuseColor", "normal"):
            source = surface.GetInput(input_name).GetConnectedSources()[0][0].source
            tex = UsdShade.Shader(source.GetPrim())
            assert tex.GetIdAttr().Get() == "UsdUVTexture"
            asset = tex.GetInput("file").Get()
            assert asset.resolvedPath and cv2.imread(asset.resolvedPath) is not None
            files.append(asset.path)
        assert len(set(files)) == maps
        assert all(f.startswith("./f_textures/") for f in files)
    foliage = stage.GetPrimAtPath("/World/Looks/Foliage_broadleaf")
    assert foliage.GetAttribute("uasim:translucencyTexture").Get().resolvedPath
    sun = UsdLux.DistantLight(stage.GetPrimAtPath("/World/Sun"))
    assert sun.GetNormalizeAttr().Get() is True and sun.GetAngleAttr().Get() == pytest.approx(0.53)
    dome = UsdLux.DomeLight(stage.GetPrimAtPath("/World/Sky"))
    assert dome.GetTextureFormatAttr().Get() == "latlong"
    assert cv2.imread(dome.GetTextureFileAttr().Get().resolvedPath).shape == (256, 512, 3)
