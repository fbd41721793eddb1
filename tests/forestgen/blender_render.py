"""Render a USD scene with Blender's own USD importer and Cycles, and print what was lit, as JSON.

Run with a Python that has Blender's ``bpy`` module::

    python blender_render.py SCENE.usd OUT.png X_M Y_M Z_M YAW_DEG PITCH_DEG HFOV_DEG WIDTH_PX HEIGHT_PX SAMPLES

Nothing but the import, a camera at the given pose (yaw counter-clockwise from +x, pitch up) and the
render settings named here is changed: Blender's default view transform, exposure and world apply.
"""

import json
import math
import os
import sys

import bpy

(scene_path, out_path, x_m, y_m, z_m, yaw_deg, pitch_deg, hfov_deg, width_px, height_px,
 samples) = sys.argv[1:12]
bpy.ops.wm.read_factory_settings(use_empty=True)
# A new Blender file has a world (the importer turns a DomeLight into its shader); use_empty drops
# the default cube, light and camera, and the world with them.
bpy.context.scene.world = bpy.data.worlds.new("World")
result = bpy.ops.wm.usd_import(filepath=scene_path)
scene = bpy.context.scene
cam_data = bpy.data.cameras.new("Camera")
cam_data.sensor_fit = "HORIZONTAL"
cam_data.angle = math.radians(float(hfov_deg))
cam_data.clip_end = 5000.0
cam = bpy.data.objects.new("Camera", cam_data)
scene.collection.objects.link(cam)
cam.location = (float(x_m), float(y_m), float(z_m))
# A Blender camera looks along its -z; +90 deg about x turns it to +y, then the yaw about z.
cam.rotation_euler = (math.radians(90.0 + float(pitch_deg)), 0.0, math.radians(float(yaw_deg) - 90.0))
scene.camera = cam
scene.render.engine = "CYCLES"
scene.cycles.device = "CPU"
scene.cycles.samples = int(samples)
scene.cycles.use_denoising = False
scene.render.resolution_x = int(width_px)
scene.render.resolution_y = int(height_px)
scene.render.resolution_percentage = 100
scene.render.image_settings.file_format = "PNG"
scene.render.image_settings.color_mode = "RGB"
scene.render.filepath = os.path.abspath(out_path)
bpy.ops.render.render(write_still=True)
lights = {o.name: {"type": o.data.type, "energy": o.data.energy, "normalize": o.data.normalize,
                   "angle_deg": math.degrees(getattr(o.data, "angle", 0.0))}
          for o in bpy.data.objects if o.type == "LIGHT"}
world = scene.world
world_nodes = sorted(n.bl_idname for n in world.node_tree.nodes) if world and world.use_nodes else []
images = sorted(i.filepath for i in bpy.data.images if i.filepath)
print(json.dumps({
    "result": sorted(result),
    "lights": lights,
    "world_nodes": world_nodes,
    "images": images,
    "view_transform": scene.view_settings.view_transform,
    "blender": bpy.app.version_string,
}))
