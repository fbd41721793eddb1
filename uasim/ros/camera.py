"""Camera frames as ROS 2 topics: ``/uav/camera/<name>/image_raw`` (rgb8), ``.../depth`` (32FC1, planar
depth in metres along the optical axis, NaN where the pixel has none) and ``.../camera_info`` (the
OpenCV pinhole K, P = [K | 0], and the ``plumb_bob`` distortion k1, k2, p1, p2, k3), all in the
``<name>_optical`` frame (x right, y down, z forward)."""

from __future__ import annotations

import numpy as np

from uasim.ros.bag import BagWriter, stamp_ns
from uasim.ros.messages import header, make

__all__ = ["CameraTopics"]


class CameraTopics:
    """The three topics of one camera (a ``uasim.scenes.camera.CameraConfig``) in ``bag``;
    ``write(t_s, frame)`` adds one rendered ``Frame``."""

    def __init__(self, bag: BagWriter, config) -> None:
        self.bag, self.config = bag, config
        self.base = f"/uav/camera/{config.name}"
        self.frame_id = f"{config.name}_optical"
        bag.topic(f"{self.base}/camera_info", "sensor_msgs/msg/CameraInfo")
        bag.topic(f"{self.base}/depth", "sensor_msgs/msg/Image")
        if config.type == "camera":
            bag.topic(f"{self.base}/image_raw", "sensor_msgs/msg/Image")
        k = np.asarray(config.camera_matrix, float)
        p = np.zeros((3, 4))
        p[:, :3] = k
        self._info = dict(height=int(config.height_px), width=int(config.width_px), distortion_model="plumb_bob",
                          d=np.asarray(config.distortion, float), k=k.reshape(-1), r=np.eye(3).reshape(-1),
                          p=p.reshape(-1))

    def write(self, t_s: float, frame) -> None:
        bag, ns = self.bag, stamp_ns(t_s)
        h, w = int(self.config.height_px), int(self.config.width_px)
        image = bag.types["sensor_msgs/msg/Image"]
        bag.write(f"{self.base}/camera_info", ns, make("sensor_msgs/msg/CameraInfo", header=header(ns, self.frame_id),
                                                     **self._info))
        depth = np.where(frame.valid, frame.depth_z_m, np.nan).astype("<f4")
        bag.write(f"{self.base}/depth", ns, image(header=header(ns, self.frame_id), height=h, width=w, encoding="32FC1",
                                                  is_bigendian=0, step=4 * w,
                                                  data=np.frombuffer(depth.tobytes(), np.uint8)))
        if frame.rgb is not None:
            rgb = np.ascontiguousarray(frame.rgb, np.uint8)
            bag.write(f"{self.base}/image_raw", ns, image(header=header(ns, self.frame_id), height=h, width=w,
                                                          encoding="rgb8", is_bigendian=0, step=3 * w,
                                                          data=rgb.reshape(-1)))
