"""scenes: load USD (or OBJ/PLY/GLB) scenes into Open3D ray casting; LIDAR scans and camera images.

Open3D is imported only through ``uasim.scenes._open3d`` and only when a name here is first used.
"""

from uasim._lazy import lazy_exports

_EXPORTS = {
    "Scene": "uasim.scenes.raycast",
    "Hits": "uasim.scenes.raycast",
    "SceneMesh": "uasim.scenes.raycast",
    "Material": "uasim.scenes.materials",
    "load_scene": "uasim.scenes.loading",
    "scene_info": "uasim.scenes.files",
    "load_sensor": "uasim.scenes.sensors",
    "list_presets": "uasim.scenes.sensors",
    "LidarConfig": "uasim.scenes.lidar",
    "Lidar": "uasim.scenes.lidar",
    "LidarRangeSensor": "uasim.scenes.lidar",
    "CameraConfig": "uasim.scenes.camera",
    "render": "uasim.scenes.render",
}
__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
