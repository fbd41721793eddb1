"""ROS 2 recordings of flights and renders: MCAP bags that Foxglove, ``ros2 bag`` and rosbags open.

- :mod:`uasim.ros.bag`: the writer (rosbags, rosbag2 version 9, MCAP storage, zstd chunks, MCAP
  metadata), sim-time stamps (:data:`~uasim.ros.bag.EPOCH_NS`), atomic output (:func:`~uasim.ros.bag.bag_output`).
- :mod:`uasim.ros.flight`: the topics of a flight and the recorder that watches ``simulate``.
- :mod:`uasim.ros.camera`: camera images, depth and calibration.
- :mod:`uasim.ros.record`: the compositions ``run_flight(..., bag=)`` and ``uasim render --bag`` call.

Like :mod:`uasim.pipeline`, this package composes the others (flightsim's types, scenes' sensors);
nothing below it imports it.
"""

from uasim.ros.bag import EPOCH_NS, BagWriter, bag_output, check_bag_path, stamp_ns

__all__ = ["EPOCH_NS", "RECORD_MODES", "BagWriter", "bag_output", "check_bag_path", "stamp_ns"]

# What a sweep records (``record`` in a sweep file): nothing, the runs that did not complete, every run.
RECORD_MODES = ("none", "failures", "all")
