"""Render one camera frame of a USD scene with Blender's Cycles; run by uasim.scenes.cycles.

Run with a Python that has Blender's ``bpy`` module: ``python _blender_frame.py JOB.json``. The job names
the scene, the camera (Blender's camera matrix, lens, sensor shift, resolution), the sun direction,
samples, denoising and exposure, and two output PNGs: the RGB frame (Blender's default view transform)
and a coverage mask (one sample at the pixel centre on a transparent film: alpha 0 where the pixel sees
the sky). Prints one JSON line. Imports nothing of uasim.
"""

import json
import os
import sys

# This file's folder holds uasim's own modules (cycles.py among them): keep them from shadowing
# Blender's add-ons of the same names.
sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != os.path.dirname(os.path.abspath(__file__))]

import bpy  # noqa: E402
import mathutils  # noqa: E402

job = json.loads(open(sys.argv[-1]).read())
bpy.ops.wm.read_factory_settings(use_empty=True)
scene = bpy.context.scene
scene.world = bpy.data.worlds.new("World")  # as a new Blender file has: the importer puts the DomeLight here
bpy.ops.wm.usd_import(filepath=job["scene"])
data = bpy.data.cameras.new("Camera")
data.sensor_fit = "HORIZONTAL"
data.sensor_width = 36.0
data.lens = job["lens_mm"]
data.shift_x, data.shift_y = job["shift"]
data.clip_start, data.clip_end = job["clip_m"]
cam = bpy.data.objects.new("Camera", data)
scene.collection.objects.link(cam)
cam.matrix_world = mathutils.Matrix(job["matrix_world"])
scene.camera = cam
sun = next((o for o in bpy.data.objects if o.type == "LIGHT" and o.data.type == "SUN"), None)
if sun is not None and job.get("sun_w"):
    turn = mathutils.Vector(job["sun_w"]).to_track_quat("Z", "Y").to_matrix().to_4x4()  # local +z to the sun
    sun.matrix_world = turn
scene.render.engine = "CYCLES"
scene.cycles.device = "CPU"
scene.cycles.seed = int(job["seed"])
scene.render.resolution_x, scene.render.resolution_y = job["size_px"]
scene.render.resolution_percentage = 100
scene.view_settings.exposure = float(job["exposure_ev"])
scene.render.image_settings.file_format = "PNG"
scene.cycles.samples = int(job["samples"])
scene.cycles.use_denoising = bool(job["denoise"])
scene.render.image_settings.color_mode = "RGB"
scene.render.filepath = job["rgb_path"]
bpy.ops.render.render(write_still=True)
# Coverage: one sample at each pixel centre, no bounces, transparent film.
scene.render.film_transparent = True
scene.cycles.samples = 1
scene.cycles.use_denoising = False
scene.cycles.filter_width = 0.01
scene.cycles.max_bounces = 0
scene.render.image_settings.color_mode = "RGBA"
scene.render.filepath = job["mask_path"]
bpy.ops.render.render(write_still=True)
print(json.dumps({"blender": bpy.app.version_string, "sun": sun is not None}))
