"""scenes.render as a library: poses it refuses before rendering anything."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from uasim.errors import InputError
from uasim.frames import world_from_body
from uasim.scenes.render import parse_pose, render


@pytest.mark.parametrize("text", ["1,2,3", "1,2,3,4,5", "1,2,3,4,5,6,7"])
def test_a_pose_has_4_or_6_numbers(text):
    n = len(text.split(","))
    with pytest.raises(InputError, match=rf"--pose must be X,Y,Z,YAW_DEG\[,PITCH_DEG,ROLL_DEG\] numbers, got '{text}' "
                                         rf"\({n} numbers; give 4 or 6\)$"):
        parse_pose(text)
    np.testing.assert_allclose(parse_pose("1,2,3,90")[:3, 3], [1, 2, 3])
    np.testing.assert_allclose(parse_pose("1,2,3,90,0,0"), parse_pose("1,2,3,90"))


def test_poses_outside_the_scene_are_refused_and_nothing_is_written(tmp_path):
    trimesh.creation.box(extents=(20.0, 20.0, 4.0)).export(tmp_path / "room.obj")
    out = tmp_path / "out"
    with pytest.raises(InputError, match=r"^pose \(500\.0, 0\.0, 1\.0\) is outside the scene bounds \[-10, -10, 10, 10\]"):
        render(tmp_path / "room.obj", poses=world_from_body(500.0, 0.0, 1.0, 0.0, 0.0, 0.0), times_s=[0.0],
               sensors=["generic-2d"], out_dir=out)
    track = np.stack([world_from_body(x, 0.0, 1.0, 0.0, 0.0, 0.0) for x in (0.0, 5.0, -30.0)])
    with pytest.raises(InputError, match=r"^pose at t = 0\.2 s \(-30\.0, 0\.0, 1\.0\) is outside the scene bounds"):
        render(tmp_path / "room.obj", poses=track, times_s=[0.0, 0.1, 0.2], sensors=["generic-2d"], out_dir=out)
    assert not out.exists()
