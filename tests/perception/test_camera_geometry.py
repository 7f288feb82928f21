"""Projection and back-projection onto the table plane invert each other."""

import numpy as np
import pytest

from perception.camera_geometry import backproject_to_plane, project
from perception.synthetic import default_camera, top_down_camera


@pytest.mark.parametrize("camera", [default_camera(), top_down_camera()])
def test_round_trip_on_the_table(camera):
    rng = np.random.default_rng(0)
    p_W = np.column_stack([rng.uniform(0.4, 0.8, 50), rng.uniform(-0.2, 0.2, 50), np.zeros(50)])
    uv = project(camera.K, camera.X_WC, p_W)
    assert np.all(np.isfinite(uv))
    back = backproject_to_plane(camera.K, camera.X_WC, uv)
    np.testing.assert_allclose(back, p_W, atol=1e-9)
    # A raised plane: points at z = 0.05 come back at z = 0.05.
    p_up = p_W + [0.0, 0.0, 0.05]
    up = backproject_to_plane(
        camera.K, camera.X_WC, project(camera.K, camera.X_WC, p_up), offset=0.05
    )
    np.testing.assert_allclose(up, p_up, atol=1e-9)


def test_behind_and_bad_input():
    camera = top_down_camera()
    behind = camera.X_WC[:3, 3] + [0.0, 0.0, 1.0]  # above the camera looking down
    assert np.all(np.isnan(project(camera.K, camera.X_WC, behind)))
    # A plane above the camera is hit behind it: NaN.
    assert np.all(np.isnan(backproject_to_plane(camera.K, camera.X_WC, [320.0, 240.0], offset=5.0)))
    with pytest.raises(ValueError, match="uv: expected shape"):
        backproject_to_plane(camera.K, camera.X_WC, np.zeros((3, 3)))
    with pytest.raises(ValueError, match="normal_W"):
        backproject_to_plane(camera.K, camera.X_WC, [1.0, 2.0], normal_W=(0, 0, 0))
