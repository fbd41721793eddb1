"""Camera frames on disk: images, labels, poses and annotations in the formats vision tools read.

:func:`write_camera_frames` renders a camera along poses and writes, into one folder per sensor::

    rgb/000000.png          8-bit sRGB (not for a depth_camera)
    depth/000000.png        16-bit planar depth z in counts of ``depth_png_scale_m`` (default 0.001 m:
                            millimetres); 0 = no depth, and also beyond 65535 counts (65.535 m at
                            the default), where the PNG cannot hold it
    depth/000000.npy        float32 planar depth z in metres; 0 = no depth
    normals/000000.png      8-bit unit normals in the camera's optical frame (x right, y down,
                            z forward; the frame of poses.txt, not the world), turned to face the
                            camera (n . ray <= 0 along the pixel's ray), stored as round(255 (n + 1) / 2)
                            per channel (R = x, G = y, B = z); (0, 0, 0) = no surface
    semantic/000000.png     16-bit class: 0 = no surface (sky, or beyond range_max_m), k = class k - 1
    instance/000000.png     16-bit instance: 0 = no surface, k = the k-th instance seen in the sequence
    semantic_preview/000000.png  8-bit RGB view of the classes (a fixed palette, :func:`semantic_colours`)
    instance_preview/000000.png  8-bit RGB view of the instances (a colour hashed from the instance id,
                            :func:`instance_colours`: a tree has the same colour in every sequence);
                            black = no surface in both; not written with ``label_previews = false``
    labels.json             PNG value -> class name and preview colour; instance PNG value -> instance
                            id, class, tree id, species, preview colour; the depth scale and the
                            normals' frame
    transforms.json         nerfstudio / instant-ngp camera file (OPENCV model)
    poses.txt               TUM trajectory: timestamp tx ty tz qx qy qz qw (optical frame in world)
    annotations.json        COCO instance annotations of the trees (bbox, area, compressed RLE)

Conventions. ``transforms.json`` follows nerfstudio: ``transform_matrix`` is camera-to-world with the
OpenGL camera axes (x right, y up, z back), i.e. ``world_from_optical @ diag(1, -1, -1, 1)``; its
principal point is in the convention of nerfstudio and COLMAP, where a pixel's centre is at
``+0.5`` (nerfstudio casts through ``(i + 0.5 - cx) / fx``), so ``cx = cx_opencv + 0.5``. The
focal lengths and distortion keys are OpenCV's. COCO boxes are ``[x, y, w, h]`` in whole pixels
enclosing the mask exactly (``x`` the first column, ``w`` the number of columns); COCO image ids are
the frame number + 1 (ids start at 1, as pycocotools' evaluation expects).
"""

from __future__ import annotations

import dataclasses
import json
import os
from collections.abc import Callable
from pathlib import Path

import numpy as np

from uasim.scenes.camera import CameraConfig, Frame, render_frame
from uasim.errors import InputError

__all__ = [
    "SEMANTIC_PALETTE",
    "InstanceCodes",
    "coco_instances",
    "encode_normals",
    "instance_colours",
    "nerfstudio_from_opencv",
    "semantic_colours",
    "tum_line",
    "write_camera_frames",
]

_MAX_U16 = 65535
_GL_FROM_CV = np.diag([1.0, -1.0, -1.0, 1.0])  # OpenCV optical axes -> OpenGL camera axes
# Preview colours of semantic classes 0, 1, ... (8-bit sRGB; matplotlib's tab20 palette); classes past
# the palette get hashed colours like instances.
SEMANTIC_PALETTE = np.array([
    (31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189), (140, 86, 75),
    (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207), (174, 199, 232), (255, 187, 120),
    (152, 223, 138), (255, 152, 150), (197, 176, 213), (196, 156, 148), (247, 182, 210), (199, 199, 199),
    (219, 219, 141), (158, 218, 229),
], np.uint8)
_HASH_MIN = 48  # hashed colour channels lie in 48..255: never black (no surface) nor near it


class InstanceCodes:
    """Compact 16-bit codes for instance ids, assigned in order of first appearance (1, 2, ...).

    Ids new in a frame get codes in ascending id order, so the codes are a pure function of the
    frames. ``classes`` keeps the class id each instance was first seen with.
    """

    def __init__(self) -> None:
        self.ids = np.zeros(0, np.int64)  # sorted instance ids
        self.codes = np.zeros(0, np.int64)  # their codes
        self.first_class = np.zeros(0, np.int32)
        self.count = 0

    def encode(self, instance_id: np.ndarray, class_id: np.ndarray, hit: np.ndarray) -> np.ndarray:
        """uint16 code image (same shape) for one frame: 0 where not ``hit``."""
        flat_ids = instance_id.ravel()
        flat_hit = hit.ravel()
        out = np.zeros(flat_ids.shape, np.uint16)
        if not flat_hit.any():
            return out.reshape(instance_id.shape)
        seen = flat_ids[flat_hit]
        uniq, first, inverse = np.unique(seen, return_index=True, return_inverse=True)
        if len(self.ids):
            pos = np.minimum(np.searchsorted(self.ids, uniq), len(self.ids) - 1)
            new = self.ids[pos] != uniq
        else:
            new = np.ones(len(uniq), bool)
        n_new = int(new.sum())
        if self.count + n_new > _MAX_U16:
            raise InputError(
                f"more than {_MAX_U16} distinct instances in the sequence: 16-bit instance images cannot hold them"
            )
        if n_new:
            new_codes = self.count + 1 + np.arange(n_new)
            self.count += n_new
            ids = np.concatenate([self.ids, uniq[new]])
            codes = np.concatenate([self.codes, new_codes])
            classes = np.concatenate([self.first_class, class_id.ravel()[flat_hit][first[new]].astype(np.int32)])
            order = np.argsort(ids, kind="stable")
            self.ids, self.codes, self.first_class = ids[order], codes[order], classes[order]
        code_of_uniq = self.codes[np.searchsorted(self.ids, uniq)]
        out[flat_hit] = code_of_uniq[inverse].astype(np.uint16)
        return out.reshape(instance_id.shape)


def instance_colours(instance_ids: np.ndarray) -> np.ndarray:
    """uint8 (N, 3) preview colours of instance ids: three bytes of a 64-bit hash (splitmix64's
    finaliser) of each id, each scaled into 48..255, so the same id has the same colour everywhere."""
    z = np.asarray(instance_ids, np.int64).reshape(-1).astype(np.uint64) + np.uint64(0x9E3779B97F4A7C15)
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    z ^= z >> np.uint64(31)
    channels = np.stack([(z >> np.uint64(8 * k)) & np.uint64(0xFF) for k in range(3)], axis=1).astype(np.int64)
    return (_HASH_MIN + channels * (255 - _HASH_MIN) // 255).astype(np.uint8)


def semantic_colours(n_classes: int) -> np.ndarray:
    """uint8 (n_classes + 1, 3): the preview colour of each semantic PNG value (row 0, no surface: black;
    row k + 1: class k, :data:`SEMANTIC_PALETTE` then hashed colours)."""
    table = np.zeros((n_classes + 1, 3), np.uint8)
    k = min(n_classes, len(SEMANTIC_PALETTE))
    table[1:k + 1] = SEMANTIC_PALETTE[:k]
    table[k + 1:] = instance_colours(np.arange(k, n_classes))
    return table


def encode_normals(normal_c: np.ndarray, hit: np.ndarray) -> np.ndarray:
    """uint8 (H, W, 3) image of unit normals: round(255 (n + 1) / 2), (0, 0, 0) where not ``hit``."""
    img = np.round((np.clip(normal_c, -1.0, 1.0) + 1.0) * 127.5).astype(np.uint8)
    img[~hit] = 0
    return img


def nerfstudio_from_opencv(world_from_camera: np.ndarray) -> np.ndarray:
    """nerfstudio camera-to-world (OpenGL axes: x right, y up, z back) from an OpenCV world_from_camera."""
    return np.asarray(world_from_camera, dtype=float) @ _GL_FROM_CV


def tum_line(t_s: float, world_from_camera: np.ndarray) -> str:
    """One TUM trajectory line ``timestamp tx ty tz qx qy qz qw`` (quaternion with qw >= 0)."""
    from scipy.spatial.transform import Rotation

    q = Rotation.from_matrix(np.asarray(world_from_camera)[:3, :3]).as_quat()  # (x, y, z, w)
    if q[3] < 0:
        q = -q
    tx, ty, tz = np.asarray(world_from_camera)[:3, 3]
    return " ".join(f"{v:.9f}" for v in (t_s, tx, ty, tz, *q))


def coco_instances(codes: np.ndarray, wanted: np.ndarray) -> list[dict]:
    """COCO masks of the instance codes ``wanted`` present in a (H, W) code image.

    Returns one dict per present code (ascending): ``code``, ``bbox`` [x, y, w, h] (whole pixels, exact),
    ``area`` (pixel count) and ``segmentation`` (compressed RLE with str counts, pycocotools'
    format). All instances are run-length encoded together in column-major order, as COCO's RLE is.
    """
    from pycocotools import mask as mask_util

    h, w = codes.shape
    flat = np.ascontiguousarray(codes.T).ravel()  # column-major (Fortran) pixel order
    n = flat.size
    change = np.flatnonzero(flat[1:] != flat[:-1]) + 1
    starts = np.concatenate([[0], change])
    ends = np.concatenate([change, [n]])
    vals = flat[starts]
    keep = np.isin(vals, wanted)
    if not keep.any():
        return []
    starts, ends, vals = starts[keep], ends[keep], vals[keep]
    order = np.argsort(vals, kind="stable")  # group runs by code, pixel order kept within a code
    starts, ends, vals = starts[order], ends[order], vals[order]
    first = np.concatenate([[True], vals[1:] != vals[:-1]])
    group_start = np.flatnonzero(first)
    group_end = np.concatenate([group_start[1:], [len(vals)]])
    prev_end = np.concatenate([[0], ends[:-1]])
    prev_end[first] = 0
    lengths = ends - starts
    counts = np.empty(2 * len(starts), np.int64)
    counts[0::2] = starts - prev_end
    counts[1::2] = lengths
    area = np.add.reduceat(lengths, group_start)
    # Bounding boxes: columns from the first and last run; rows per run (a run that wraps into the
    # next column covers the whole column height there).
    col0, col1 = starts // h, (ends - 1) // h
    wraps = col1 > col0
    row_lo = np.where(wraps, 0, starts % h)
    row_hi = np.where(wraps, h - 1, (ends - 1) % h)
    x0 = col0[group_start]
    x1 = col1[group_end - 1]
    y0 = np.minimum.reduceat(row_lo, group_start)
    y1 = np.maximum.reduceat(row_hi, group_start)
    tails = n - ends[group_end - 1]
    objs = [
        {"size": [h, w], "counts": counts[2 * a:2 * b].tolist() + [int(tail)]}
        for a, b, tail in zip(group_start, group_end, tails)
    ]
    rles = mask_util.frPyObjects(objs, h, w)
    out = []
    for k, rle in enumerate(rles):  # one annotation per visible instance
        out.append({
            "code": int(vals[group_start[k]]),
            "bbox": [int(x0[k]), int(y0[k]), int(x1[k] - x0[k] + 1), int(y1[k] - y0[k] + 1)],
            "area": int(area[k]),
            "segmentation": {"size": [h, w], "counts": rle["counts"].decode("ascii")},
        })
    return out


def _tree_lookup(scene, ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(is a tree of the scene's tree table, species name or '') for instance ids."""
    table = getattr(scene, "tree_table", None)
    found = np.zeros(len(ids), bool)
    species = np.full(len(ids), "", dtype=object)
    if table is None or len(table) == 0 or len(ids) == 0:
        return found, species
    tid = np.asarray(table.id, dtype=np.int64)
    order = np.argsort(tid, kind="stable")
    pos = np.clip(np.searchsorted(tid[order], ids), 0, len(tid) - 1)
    found = tid[order][pos] == ids
    species[found] = np.asarray(table.species)[order[pos[found]]].astype(str)
    return found, species


def _check_inputs(config, poses, times_s) -> tuple[np.ndarray, np.ndarray]:
    if not isinstance(config, CameraConfig):
        raise InputError(f"config must be a CameraConfig, got {type(config).__name__}")
    poses = np.asarray(poses, dtype=float)
    if poses.shape == (4, 4):
        poses = poses[None]
    if poses.ndim != 3 or poses.shape[1:] != (4, 4) or len(poses) == 0:
        raise InputError(f"poses must have shape (T, 4, 4) with T >= 1, got {poses.shape}")
    times = np.atleast_1d(np.asarray(times_s, dtype=float))
    if times.shape != (len(poses),):
        raise InputError(f"times_s must have one time per pose ({len(poses)}), got shape {times.shape}")
    if not (np.isfinite(poses).all() and np.isfinite(times).all()):
        raise InputError("poses and times_s must be finite")
    return poses, times


def write_camera_frames(
    scene,
    config: CameraConfig,
    poses: np.ndarray,
    times_s: np.ndarray,
    out_dir: str | os.PathLike,
    rng: np.random.Generator,
    progress: Callable[[int], object] | None = None,
    on_frame: Callable[[float, Frame], object] | None = None,
    scene_path: str | os.PathLike | None = None,
) -> int:
    """Render ``config`` at each vehicle pose ``poses`` (T, 4, 4) world_from_body and write the frames.

    ``times_s`` (T,) are the frame times in seconds (TUM timestamps, ``time_s`` in the JSON files).
    ``out_dir`` is the sensor's folder (created if missing; the CLI passes a temporary folder that it
    moves into place). ``rng`` draws the depth noise, frame after frame. ``progress(1)`` is called
    after each frame; ``on_frame(t_s, frame)`` is handed each rendered frame (a recording). Returns the
    number of frames written. See the module docstring for the files. With ``config.renderer ==
    "cycles"`` the RGB images come from Cycles rendering ``scene_path`` (the file ``scene`` was loaded
    from) at the same poses (:func:`uasim.scenes.cycles.render_cycles`).
    """
    import cv2

    poses, times = _check_inputs(config, poses, times_s)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    folders = (["depth", "normals", "semantic", "instance"] + (["rgb"] if config.type == "camera" else [])
               + (["semantic_preview", "instance_preview"] if config.label_previews else []))
    for name in folders:
        (out / name).mkdir(exist_ok=True)
    png = [cv2.IMWRITE_PNG_COMPRESSION, 1]
    image_dir = "rgb" if config.type == "camera" else "depth"

    codes = InstanceCodes()
    ns_frames, tum, coco_images, coco_annotations = [], [], [], []
    class_names = tuple(getattr(scene, "class_names", ()))
    semantic_bgr = np.ascontiguousarray(semantic_colours(len(class_names))[:, ::-1])
    tree_class = [i for i, c in enumerate(class_names) if str(c).lower() == "tree"]
    categories: dict[str, int] = {}
    table = getattr(scene, "tree_table", None)
    if table is not None and len(table):
        for sp in sorted({str(s) for s in np.asarray(table.species)}):
            categories[sp] = len(categories) + 1

    cycles = config.type == "camera" and config.renderer == "cycles"
    if cycles:
        from uasim.scenes.cycles import blender_python, render_cycles

        blender_python()  # no Blender: one clear error before any frame
        if scene_path is None:
            raise InputError(f"camera {config.name!r} renders with cycles: it needs the scene's file (scene_path)")
    for i, (pose, t_s) in enumerate(zip(poses, times)):
        frame: Frame = render_frame(scene, config, pose, rng)
        if cycles:
            rgb = render_cycles(scene_path, config, pose, samples=config.cycles_samples,
                                denoise=config.cycles_denoise, seed=i).rgb
            frame = dataclasses.replace(frame, rgb=rgb)
        if on_frame is not None:
            on_frame(float(t_s), frame)
        stem = f"{i:06d}"
        counts = np.round(frame.depth_z_m.astype(np.float64) / config.depth_png_scale_m)
        counts[(counts > _MAX_U16) | ~frame.valid] = 0
        cv2.imwrite(str(out / "depth" / f"{stem}.png"), counts.astype(np.uint16), png)
        np.save(out / "depth" / f"{stem}.npy", frame.depth_z_m.astype(np.float32))
        normals = encode_normals(frame.normal_camera(), frame.hit)
        cv2.imwrite(str(out / "normals" / f"{stem}.png"), normals[..., ::-1], png)
        semantic = np.where(frame.hit, frame.class_id + 1, 0).astype(np.uint16)
        cv2.imwrite(str(out / "semantic" / f"{stem}.png"), semantic, png)
        inst = codes.encode(frame.instance_id, frame.class_id, frame.hit)
        cv2.imwrite(str(out / "instance" / f"{stem}.png"), inst, png)
        if config.label_previews:
            cv2.imwrite(str(out / "semantic_preview" / f"{stem}.png"), semantic_bgr[semantic], png)
            code_bgr = np.zeros((codes.count + 1, 3), np.uint8)  # code -> colour of its instance id (BGR)
            code_bgr[codes.codes] = instance_colours(codes.ids)[:, ::-1]
            cv2.imwrite(str(out / "instance_preview" / f"{stem}.png"), code_bgr[inst], png)
        if frame.rgb is not None:
            cv2.imwrite(str(out / "rgb" / f"{stem}.png"), frame.rgb[..., ::-1], png)

        c2w = nerfstudio_from_opencv(frame.world_from_camera)
        ns_frames.append({
            "file_path": f"{image_dir}/{stem}.png",
            "depth_file_path": f"depth/{stem}.png",
            "transform_matrix": c2w.tolist(),
            "time_s": float(t_s),
        })
        tum.append(tum_line(float(t_s), frame.world_from_camera))

        # COCO: the trees visible in this frame.
        is_tree, species = _tree_lookup(scene, codes.ids)
        if not categories:
            is_tree = np.isin(codes.first_class, tree_class)
        tree_codes = codes.codes[is_tree]
        image_id = i + 1
        coco_images.append({
            "id": image_id, "file_name": f"{image_dir}/{stem}.png", "width": config.width_px,
            "height": config.height_px, "time_s": float(t_s),
        })
        if len(tree_codes):
            code_to_row = dict(zip(codes.codes[is_tree].tolist(), np.flatnonzero(is_tree).tolist()))
            for ann in coco_instances(inst, tree_codes):
                row = code_to_row[ann["code"]]
                cat = categories.get(str(species[row]), 0) if categories else 1
                coco_annotations.append({
                    "id": len(coco_annotations) + 1, "image_id": image_id, "category_id": cat,
                    "bbox": ann["bbox"], "area": ann["area"], "segmentation": ann["segmentation"],
                    "iscrowd": 0, "instance_id": int(codes.ids[row]),
                })
        if progress is not None:
            progress(1)

    _write_json(out / "labels.json", _labels(scene, class_names, codes, config.depth_png_scale_m))
    _write_json(out / "transforms.json", {
        "camera_model": "OPENCV",
        "fl_x": config.fx_px, "fl_y": config.fy_px,
        "cx": config.cx_px + 0.5, "cy": config.cy_px + 0.5,
        "w": config.width_px, "h": config.height_px,
        "k1": config.k1, "k2": config.k2, "p1": config.p1, "p2": config.p2, "k3": config.k3,
        "depth_unit_scale_factor": config.depth_png_scale_m,
        "frames": ns_frames,
    })
    (out / "poses.txt").write_text(
        f"# {config.name}: camera (optical frame x right, y down, z forward) in the world (ENU, m)\n"
        "# timestamp tx ty tz qx qy qz qw\n" + "\n".join(tum) + "\n"
    )
    cats = [{"id": k, "name": name, "supercategory": "tree"} for name, k in categories.items()]
    if not categories:
        cats = [{"id": 1, "name": "tree", "supercategory": "tree"}]
    _write_json(out / "annotations.json", {
        "info": {"description": f"uasim camera {config.name}", "version": "1.0"},
        "images": coco_images, "categories": cats, "annotations": coco_annotations,
    })
    return len(poses)


def _labels(scene, class_names, codes: InstanceCodes, depth_png_scale_m: float) -> dict:
    is_tree, species = _tree_lookup(scene, codes.ids)
    colours = instance_colours(codes.ids).tolist()
    names = getattr(scene, "instance_names", None)
    order = np.argsort(codes.codes)
    instances = {}
    for row in order:  # one entry per instance seen
        iid = int(codes.ids[row])
        cid = int(codes.first_class[row])
        entry = {"instance_id": iid, "class": str(class_names[cid]) if 0 <= cid < len(class_names) else "",
                 "preview_rgb": colours[row]}
        if names is not None:
            try:
                entry["name"] = str(names[iid])
            except (KeyError, IndexError):
                pass
        if is_tree[row]:
            entry["tree_id"] = iid
            entry["species"] = str(species[row])
        instances[str(int(codes.codes[row]))] = entry
    max_m = _MAX_U16 * depth_png_scale_m
    return {
        "semantic": {"0": "none", **{str(k + 1): str(c) for k, c in enumerate(class_names)}},
        "semantic_preview": {str(k): rgb for k, rgb in enumerate(semantic_colours(len(class_names)).tolist())},
        "instance": {"0": None, **instances},
        "instance_preview": "semantic_preview/ and instance_preview/ are 8-bit RGB views of the semantic and "
                            "instance PNGs: semantic_preview maps each semantic value to its colour, each "
                            "instance's preview_rgb is hashed from its instance id; [0, 0, 0] = no surface",
        "depth": {
            "png": f"uint16 planar depth z in counts of png_scale_m metres; 0 = no depth, and also beyond "
                   f"png_max_m = 65535 counts ({max_m:g} m), which a 16-bit PNG cannot hold",
            "png_scale_m": depth_png_scale_m,
            "png_max_m": max_m,
            "npy": "float32 planar depth z in metres (every depth); 0 = no depth",
        },
        "normals": {
            "frame": "camera optical frame: x right, y down, z forward (the camera of poses.txt; not the world "
                     "frame, not transforms.json's OpenGL axes); world normal = R_world_from_camera @ n",
            "facing": "turned to face the camera: n . ray <= 0 along the pixel's ray",
            "png": "RGB = round(255 (n + 1) / 2) of (x, y, z); n = png / 127.5 - 1; (0, 0, 0) = no surface",
        },
    }


def _write_json(path: Path, data) -> None:
    path.write_text(json.dumps(data, indent=1) + "\n")
