"""The eyeball placed behind a fitted eye opening (eyes.fit_eyeball_sphere)."""
import numpy as np
import pytest

from toonface.fit.eyes import EYEBALL_MAX_RADIUS, fit_eyeball_sphere


def _opening(width, height, corner_depth, upper_back):
    """An eye-opening loop (k, 3): an ellipse ``width`` x ``height`` in x-y, its corners curving
    ``corner_depth`` back (-z) and its upper lid ``upper_back`` behind the lower one."""
    t = np.linspace(0, 2 * np.pi, 32, endpoint=False)
    x, y = 0.5 * width * np.cos(t), 0.5 * height * np.sin(t)
    z = -corner_depth * np.cos(t) ** 2 - upper_back * (y > 0)
    return np.column_stack([x, y, z])


@pytest.mark.parametrize("height", [0.011, 0.003])       # an open eye, a drawn slit
def test_eyeball_sits_behind_the_opening_not_above_it(height):
    w = 0.03
    loop = _opening(w, height, corner_depth=0.006, upper_back=0.0015)
    centre, radius, axis = fit_eyeball_sphere(loop, w)
    # behind the opening and level with it (a plane fit of the slit put it 18 mm above)
    assert centre[2] < loop[:, 2].min()
    assert abs(centre[1] - loop[:, 1].mean()) < 0.15 * w
    assert axis[2] > np.cos(np.radians(16))
    # every lid vertex stays in front of the ball, and the ball is no bigger than a head holds
    assert np.linalg.norm(loop - centre, axis=1).min() > radius
    assert radius <= EYEBALL_MAX_RADIUS * w + 1e-9
