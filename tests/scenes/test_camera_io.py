"""Camera datasets on disk: PNG/NPY images, labels, COCO, nerfstudio transforms and TUM poses."""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest
from pycocotools import mask as mask_util
from pycocotools.coco import COCO

from uasim.forestgen.forest import TreeTable
from uasim.scenes.camera import CameraConfig, optical_rays, render_frame
from uasim.scenes.camera_io import (SEMANTIC_PALETTE, InstanceCodes, coco_instances, instance_colours,
                                    semantic_colours, write_camera_frames)
from uasim.scenes.materials import Material
from uasim.scenes.raycast import Scene, SceneMesh
from uasim.errors import InputError
from uasim.frames import world_from_body

BARK = Material("Bark_conifer", (0.2, 0.15, 0.11), 0.35)
LEAVES = Material("Foliage_conifer", (0.08, 0.16, 0.05), 0.45)
SOIL = Material("Ground", (0.2, 0.16, 0.11), 0.3)


def prism(x, y, r, z0, z1, instance_id, material, sides=8) -> SceneMesh:
    """A closed vertical prism (a trunk or a crude crown) with UVs."""
    a = np.linspace(0, 2 * np.pi, sides, endpoint=False)
    ring = np.stack([x + r * np.cos(a), y + r * np.sin(a)], 1)
    verts = np.concatenate([np.c_[ring, np.full(sides, z0)], np.c_[ring, np.full(sides, z1)], [[x, y, z0], [x, y, z1]]])
    faces = []
    for k in range(sides):
        j = (k + 1) % sides
        faces += [[k, j, sides + j], [k, sides + j, sides + k], [2 * sides, j, k], [2 * sides + 1, sides + k, sides + j]]
    uv = np.concatenate([np.c_[a / (2 * np.pi), np.zeros(sides)], np.c_[a / (2 * np.pi), np.ones(sides)], [[0, 0], [0, 1]]])
    return SceneMesh(verts, np.array(faces), instance_id, "tree", material, uv=uv)


@pytest.fixture(scope="module")
def forest():
    meshes = [SceneMesh(np.array([[-80, -80, 0], [80, -80, 0], [80, 80, 0], [-80, 80, 0.0]]), np.array([[0, 1, 2], [0, 2, 3]]),
                        1_000_000, "ground", SOIL)]
    rng = np.random.default_rng(2)
    xy = np.c_[rng.uniform(6, 30, 12), rng.uniform(-12, 12, 12)]
    for i, (x, y) in enumerate(xy):
        meshes.append(prism(x, y, 0.25, 0.0, 4.0, 40 + i, BARK))
        meshes.append(prism(x, y, 1.6, 3.0, 9.0, 40 + i, LEAVES, sides=10))
    n = len(xy)
    table = TreeTable(
        id=np.arange(40, 40 + n), species=np.array(["conifer", "broadleaf"] * (n // 2)), x_m=xy[:, 0], y_m=xy[:, 1],
        base_z_m=np.zeros(n), height_m=np.full(n, 9.0), crown_radius_m=np.full(n, 1.6), trunk_radius_m=np.full(n, 0.25),
        crown_base_m=np.full(n, 3.0), yaw_rad=np.zeros(n),
    )
    return Scene.from_meshes(meshes, tree_table=table)


def poses_along_x(n=3):
    x = np.linspace(-5.0, -3.0, n)
    return world_from_body(x, np.zeros(n), np.full(n, 2.0), np.full(n, 0.05)), np.linspace(10.0, 10.2, n)


CAM = CameraConfig(name="cam", width_px=96, height_px=64, hfov_deg=80.0, k1=-0.05)


def read(path):
    return cv2.imread(str(path), cv2.IMREAD_UNCHANGED)


def test_frames_images_and_labels(forest, tmp_path):
    poses, times = poses_along_x()
    calls = []
    n = write_camera_frames(forest, CAM, poses, times, tmp_path / "cam", np.random.default_rng(0), progress=calls.append)
    assert n == 3 and calls == [1, 1, 1]
    out = tmp_path / "cam"
    labels = json.loads((out / "labels.json").read_text())
    assert labels["semantic"] == {"0": "none", "1": "ground", "2": "tree"}
    for i in range(3):
        stem = f"{i:06d}"
        frame = render_frame(forest, CAM, poses[i], np.random.default_rng(0))
        rgb, depth = read(out / "rgb" / f"{stem}.png"), read(out / "depth" / f"{stem}.png")
        assert rgb.dtype == np.uint8 and rgb.shape == (64, 96, 3)
        np.testing.assert_array_equal(rgb[..., ::-1], frame.rgb)
        assert depth.dtype == np.uint16
        mm = np.round(frame.depth_z_m.astype(float) * 1000.0)
        np.testing.assert_array_equal(depth, np.where(frame.valid & (mm <= 65535), mm, 0))  # 0 past 65.535 m
        assert (mm > 65535).any()
        np.testing.assert_array_equal(np.load(out / "depth" / f"{stem}.npy"), frame.depth_z_m)
        sem, inst = read(out / "semantic" / f"{stem}.png"), read(out / "instance" / f"{stem}.png")
        assert sem.dtype == np.uint16 and inst.dtype == np.uint16
        np.testing.assert_array_equal(sem, frame.class_id + 1)
        # every instance code maps back to the instance id and class of its pixels
        for code in np.unique(inst[inst > 0]):
            entry = labels["instance"][str(code)]
            ids = np.unique(frame.instance_id[inst == code])
            assert ids.tolist() == [entry["instance_id"]]
            assert {labels["semantic"][str(c)] for c in np.unique(sem[inst == code])} == {entry["class"]}
        np.testing.assert_array_equal(inst == 0, ~frame.hit)
        normals = read(out / "normals" / f"{stem}.png")[..., ::-1].astype(float)
        decoded = normals / 127.5 - 1.0
        np.testing.assert_allclose(decoded[frame.hit], frame.normal_camera()[frame.hit], atol=1 / 127.5)
        rays = optical_rays(CAM).reshape(64, 96, 3)  # the normals face the camera: n . ray <= 0
        assert (np.sum(frame.normal_camera() * rays, axis=-1)[frame.hit] <= 1e-6).all()
    trees = [e for k, e in labels["instance"].items() if e and e["class"] == "tree"]
    assert trees and all(e["tree_id"] == e["instance_id"] and e["species"] in ("conifer", "broadleaf") for e in trees)


def test_previews_colours_map_back_to_the_labels(forest, tmp_path):
    poses, times = poses_along_x(2)
    write_camera_frames(forest, CAM, poses, times, tmp_path, np.random.default_rng(0))
    labels = json.loads((tmp_path / "labels.json").read_text())
    sem_colour = {tuple(rgb): int(v) for v, rgb in labels["semantic_preview"].items()}
    inst_colour = {tuple(e["preview_rgb"]): int(code) for code, e in labels["instance"].items() if e}
    assert len(sem_colour) == len(labels["semantic_preview"]) and len(inst_colour) == len(labels["instance"]) - 1
    assert sem_colour[(0, 0, 0)] == 0 and (0, 0, 0) not in inst_colour
    for i in range(2):
        stem = f"{i:06d}"
        sem, inst = read(tmp_path / "semantic" / f"{stem}.png"), read(tmp_path / "instance" / f"{stem}.png")
        for kind, values, lookup in (("semantic", sem, sem_colour), ("instance", inst, inst_colour)):
            preview = read(tmp_path / f"{kind}_preview" / f"{stem}.png")[..., ::-1]  # BGR on disk
            assert preview.dtype == np.uint8 and preview.shape == sem.shape + (3,)
            back = np.array([lookup.get(tuple(c), -1) if c.any() else 0 for c in preview.reshape(-1, 3)])
            np.testing.assert_array_equal(back.reshape(values.shape), values)
    # The palette is fixed, the instance colours a pure function of the instance id.
    assert [tuple(c) for c in semantic_colours(2)] == [(0, 0, 0), tuple(SEMANTIC_PALETTE[0]), tuple(SEMANTIC_PALETTE[1])]
    for e in labels["instance"].values():
        if e:
            assert e["preview_rgb"] == instance_colours(np.array([e["instance_id"]]))[0].tolist()
    many = instance_colours(np.arange(-5, 10_000))
    assert many.min() >= 48 and len({tuple(c) for c in many}) > 9_990
    np.testing.assert_array_equal(instance_colours(np.array([7, 7, 8]))[:2], instance_colours(np.array([7, 7])))
    assert len(semantic_colours(30)) == 31 and semantic_colours(30)[1:].min(axis=1).max() > 0
    off = CameraConfig(name="cam", width_px=48, height_px=32, label_previews=False)
    write_camera_frames(forest, off, poses[:1], times[:1], tmp_path / "off", np.random.default_rng(0))
    assert not (tmp_path / "off" / "semantic_preview").exists() and not (tmp_path / "off" / "instance_preview").exists()
    with pytest.raises(InputError, match="label_previews must be true or false, got 'yes'"):
        CameraConfig(label_previews="yes")


def test_depth_png_scale_sets_the_unit_and_the_cutoff(forest, tmp_path):
    cfg = CameraConfig(name="cam", width_px=96, height_px=64, hfov_deg=80.0, depth_png_scale_m=0.01)
    poses, times = poses_along_x(1)
    write_camera_frames(forest, cfg, poses, times, tmp_path, np.random.default_rng(0))
    frame = render_frame(forest, cfg, poses[0], np.random.default_rng(0))
    counts = np.round(frame.depth_z_m.astype(float) / 0.01)
    assert (frame.depth_z_m > 65.535).any()  # beyond the millimetre PNG, within the centimetre one
    np.testing.assert_array_equal(read(tmp_path / "depth" / "000000.png"),
                                  np.where(frame.valid & (counts <= 65535), counts, 0))
    labels = json.loads((tmp_path / "labels.json").read_text())
    assert labels["depth"]["png_scale_m"] == 0.01 and labels["depth"]["png_max_m"] == pytest.approx(655.35)
    assert "0 = no depth, and also beyond" in labels["depth"]["png"]
    assert "optical frame" in labels["normals"]["frame"]
    assert json.loads((tmp_path / "transforms.json").read_text())["depth_unit_scale_factor"] == 0.01
    assert CameraConfig().depth_png_scale_m == 0.001
    for bad in (0.0, -0.001, 2.0, float("nan")):
        with pytest.raises(InputError, match="depth_png_scale_m must"):
            CameraConfig(depth_png_scale_m=bad)


def test_coco_annotations_load_in_pycocotools_and_match_the_masks(forest, tmp_path):
    poses, times = poses_along_x(2)
    write_camera_frames(forest, CAM, poses, times, tmp_path, np.random.default_rng(0))
    coco = COCO(str(tmp_path / "annotations.json"))
    assert {c["name"] for c in coco.loadCats(coco.getCatIds())} == {"broadleaf", "conifer"}
    labels = json.loads((tmp_path / "labels.json").read_text())
    code_of = {e["instance_id"]: int(k) for k, e in labels["instance"].items() if e}
    species = dict(zip(forest.tree_table.id.tolist(), forest.tree_table.species.tolist()))
    total = 0
    for img in coco.loadImgs(coco.getImgIds()):
        inst = read(tmp_path / "instance" / f"{img['id'] - 1:06d}.png")
        visible_trees = {i for i in np.unique(inst) if i > 0 and labels["instance"][str(i)]["class"] == "tree"}
        anns = coco.loadAnns(coco.getAnnIds(imgIds=[img["id"]]))
        assert {code_of[a["instance_id"]] for a in anns} == visible_trees  # one annotation per visible tree
        for a in anns:
            want = inst == code_of[a["instance_id"]]
            np.testing.assert_array_equal(coco.annToMask(a).astype(bool), want)  # RLE round trip
            rows, cols = np.nonzero(want)
            assert a["bbox"] == [cols.min(), rows.min(), cols.max() - cols.min() + 1, rows.max() - rows.min() + 1]
            assert a["area"] == want.sum() and a["iscrowd"] == 0
            assert coco.loadCats(a["category_id"])[0]["name"] == species[a["instance_id"]]
            total += 1
    assert total >= 4


def test_coco_rle_is_canonical_for_random_label_images():
    rng = np.random.default_rng(7)
    codes = rng.integers(0, 5, (23, 17)).astype(np.uint16)
    codes[:, 5:9] = 3  # runs that continue from one column into the next
    codes[0, :] = 4
    anns = coco_instances(codes, np.array([1, 3, 4]))
    assert [a["code"] for a in anns] == [1, 3, 4]
    for a in anns:
        m = codes == a["code"]
        ref = mask_util.encode(np.asfortranarray(m.astype(np.uint8)))
        assert a["segmentation"]["counts"] == ref["counts"].decode()
        assert a["bbox"] == mask_util.toBbox(ref).astype(int).tolist()
        assert a["area"] == int(mask_util.area(ref)) == m.sum()
    assert coco_instances(np.zeros((4, 4), np.uint16), np.array([1])) == []


def test_instance_codes_follow_first_appearance():
    codes = InstanceCodes()
    hit = np.ones((1, 3), bool)
    cls = np.zeros((1, 3), np.int32)
    a = codes.encode(np.array([[900, 5, 900]]), cls, hit)
    b = codes.encode(np.array([[7, 5, 2**40]]), cls, np.array([[True, True, False]]))
    assert a.tolist() == [[2, 1, 2]] and b.tolist() == [[3, 1, 0]]
    assert codes.count == 3


def test_transforms_json_and_tum_poses(forest, tmp_path):
    cfg = CameraConfig(name="cam", width_px=64, height_px=48, fx=40.0, fy=41.0, cx=30.2, cy=25.1,
                       mount_xyz_m=(0.3, 0.0, -0.2), mount_rpy_deg=(0.0, -20.0, 10.0))
    poses, times = poses_along_x(2)
    write_camera_frames(forest, cfg, poses, times, tmp_path, np.random.default_rng(0))
    tf = json.loads((tmp_path / "transforms.json").read_text())
    assert tf["camera_model"] == "OPENCV" and (tf["w"], tf["h"], tf["fl_x"], tf["fl_y"]) == (64, 48, 40.0, 41.0)
    assert (tf["cx"], tf["cy"]) == (30.7, 25.6)  # nerfstudio's pixel centres are at +0.5
    tum = np.loadtxt(tmp_path / "poses.txt")
    for i, fr in enumerate(tf["frames"]):
        assert fr["file_path"] == f"rgb/{i:06d}.png" and fr["depth_file_path"] == f"depth/{i:06d}.png"
        c2w = np.array(fr["transform_matrix"])
        yaw = 0.05
        body_rot = np.array([[math.cos(yaw), -math.sin(yaw), 0], [math.sin(yaw), math.cos(yaw), 0], [0, 0, 1]])
        centre = poses[i][:3, 3] + body_rot @ [0.3, 0.0, -0.2]
        np.testing.assert_allclose(c2w[:3, 3], centre, atol=1e-12)
        # the optical axis is -z of the OpenGL camera: yaw 0.05 + 10 deg, pitched 20 deg down
        az, el = yaw + math.radians(10.0), math.radians(-20.0)
        axis = [math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)]
        np.testing.assert_allclose(c2w[:3, :3] @ [0, 0, -1], axis, atol=1e-12)
        np.testing.assert_allclose(c2w[:3, :3] @ [0, 1, 0] @ [0, 0, 1] > 0, True)  # image up is world up-ish
        # a world point seen at pixel (u, v) projects there with nerfstudio's pinhole convention
        frame = render_frame(forest, cfg, poses[i], np.random.default_rng(0))
        v, u = 17, 40
        p_w = c2w[:3, 3] + frame.range_m[v, u] * (frame.world_from_camera[:3, :3] @ optical_rays(cfg)[v * 64 + u])
        p_gl = c2w[:3, :3].T @ (p_w - c2w[:3, 3])
        u_ns = tf["fl_x"] * p_gl[0] / -p_gl[2] + tf["cx"]  # nerfstudio: x_pix + 0.5 = fx x / z + cx
        v_ns = tf["fl_y"] * -p_gl[1] / -p_gl[2] + tf["cy"]
        np.testing.assert_allclose([u_ns - 0.5, v_ns - 0.5], [u, v], atol=1e-3)
        # TUM: the same camera centre, and the quaternion rotates like world_from_camera
        t, tx, ty, tz, qx, qy, qz, qw = tum[i]
        assert t == pytest.approx(times[i], abs=1e-9)
        np.testing.assert_allclose([tx, ty, tz], centre, atol=1e-8)
        rot = np.array([
            [1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qz * qw), 2 * (qx * qz + qy * qw)],
            [2 * (qx * qy + qz * qw), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qx * qw)],
            [2 * (qx * qz - qy * qw), 2 * (qy * qz + qx * qw), 1 - 2 * (qx * qx + qy * qy)],
        ])
        np.testing.assert_allclose(rot, frame.world_from_camera[:3, :3], atol=1e-8)
        assert qw >= 0


def test_depth_camera_folder_has_no_rgb_and_points_at_depth(forest, tmp_path):
    cfg = CameraConfig(name="d435", type="depth_camera", width_px=48, height_px=32, hfov_deg=87.0, range_min_m=0.3,
                       range_max_m=10.0)
    poses, times = poses_along_x(1)
    write_camera_frames(forest, cfg, poses[0], times[:1], tmp_path, np.random.default_rng(0))
    assert not (tmp_path / "rgb").exists() and (tmp_path / "depth" / "000000.png").exists()
    tf = json.loads((tmp_path / "transforms.json").read_text())
    assert tf["frames"][0]["file_path"] == "depth/000000.png"
    depth = read(tmp_path / "depth" / "000000.png")
    assert depth.max() <= 10_000 and (depth == 0).any()  # beyond 10 m: no depth


def test_same_seed_same_bytes(forest, tmp_path):
    cfg = CameraConfig(name="cam", width_px=48, height_px=32, depth_noise_subpixel=0.08)
    poses, times = poses_along_x(2)
    for d, seed in (("a", 3), ("b", 3), ("c", 4)):
        write_camera_frames(forest, cfg, poses, times, tmp_path / d, np.random.default_rng(seed))
    files = sorted(p.relative_to(tmp_path / "a") for p in (tmp_path / "a").rglob("*") if p.is_file())
    assert len(files) == 2 * 8 + 4
    for f in files:
        assert (tmp_path / "a" / f).read_bytes() == (tmp_path / "b" / f).read_bytes(), f
    assert (tmp_path / "a/depth/000000.npy").read_bytes() != (tmp_path / "c/depth/000000.npy").read_bytes()
    assert (tmp_path / "a/rgb/000000.png").read_bytes() == (tmp_path / "c/rgb/000000.png").read_bytes()


def test_bad_inputs(forest, tmp_path):
    poses, times = poses_along_x(2)
    with pytest.raises(InputError, match=r"poses must have shape \(T, 4, 4\) with T >= 1, got \(2, 3, 4\)"):
        write_camera_frames(forest, CAM, poses[:, :3], times, tmp_path, np.random.default_rng(0))
    with pytest.raises(InputError, match=r"times_s must have one time per pose \(2\), got shape \(3,\)"):
        write_camera_frames(forest, CAM, poses, np.arange(3.0), tmp_path, np.random.default_rng(0))
    with pytest.raises(InputError, match=r"config must be a CameraConfig, got dict"):
        write_camera_frames(forest, {"type": "camera"}, poses, times, tmp_path, np.random.default_rng(0))
    bad = poses.copy()
    bad[0, 0, 3] = np.nan
    with pytest.raises(InputError, match=r"poses and times_s must be finite"):
        write_camera_frames(forest, CAM, bad, times, tmp_path, np.random.default_rng(0))
