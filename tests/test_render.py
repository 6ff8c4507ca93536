"""Off-screen renderer: UV orientation, masks, the input-image camera, depth, shading, previews."""
from __future__ import annotations

import os

import numpy as np
import pytest

from toonface.avatar import Avatar
from toonface.render import gl as render
from toonface.render.gl import (
    RenderUnavailable,
    get_context,
    image_view,
    make_preview,
    orbit_view,
    render_avatar,
    render_meshes,
)
from toonface.types import Eyeball, Pose, Texture

RED, GREEN, BLUE, YELLOW = (255, 0, 0), (0, 255, 0), (0, 0, 255), (255, 255, 0)


@pytest.fixture(scope="module", autouse=True)
def gl():
    try:
        return get_context()
    except RenderUnavailable as exc:
        if os.environ.get("CI"):
            pytest.fail(f"CI is set but no GL context: {exc}")
        pytest.skip(f"no GL context: {exc}")


def grid(x0, x1, y0, y1, z=0.0, n=4):
    """A flat (n+1)^2 grid facing +z (CCW seen from +z); uv glTF: v = 0 at the top (y1)."""
    xs, ys = np.meshgrid(np.linspace(x0, x1, n + 1), np.linspace(y0, y1, n + 1))
    verts = np.stack([xs.ravel(), ys.ravel(), np.full(xs.size, z)], axis=1)
    uv = np.stack([(verts[:, 0] - x0) / (x1 - x0), (y1 - verts[:, 1]) / (y1 - y0)], axis=1)
    faces = []
    for j in range(n):
        for i in range(n):
            a = j * (n + 1) + i
            b, c, d = a + 1, a + n + 1, a + n + 2
            faces += [(a, b, d), (a, d, c)]
    return verts, np.array(faces), uv


def solid(colour, size=8):
    return np.full((size, size, 3), colour, dtype=np.uint8)


def quadrants(size=64):
    """Top-left red, top-right green, bottom-left blue, bottom-right yellow."""
    img = np.zeros((size, size, 3), dtype=np.uint8)
    h = size // 2
    img[:h, :h], img[:h, h:], img[h:, :h], img[h:, h:] = RED, GREEN, BLUE, YELLOW
    return img


def close(pixel, colour, tol=8):
    return bool(np.all(np.abs(np.asarray(pixel, dtype=int) - np.asarray(colour)) <= tol))


def test_uv_orientation_front_view():
    v, f, uv = grid(-0.1, 0.1, -0.1, 0.1)
    view = orbit_view(v, 0.0, size=(128, 128), margin=0.1)
    rgb, mask = render_meshes([(v, f, uv, quadrants())], view, (128, 128), shading="unlit")
    assert rgb.shape == (128, 128, 3) and rgb.dtype == np.uint8
    assert mask.shape == (128, 128) and mask.dtype == bool
    # model +y is up and +x (the subject's left) is on the image's right in a front view
    assert close(rgb[32, 32], RED), rgb[32, 32]
    assert close(rgb[32, 96], GREEN), rgb[32, 96]
    assert close(rgb[96, 32], BLUE), rgb[96, 32]
    assert close(rgb[96, 96], YELLOW), rgb[96, 96]
    # top half red/green, bottom half blue/yellow: red channel-only test of the simplest case
    top_bottom = np.zeros((16, 16, 3), dtype=np.uint8)
    top_bottom[:8] = RED
    top_bottom[8:] = BLUE
    rgb2, _ = render_meshes([(v, f, uv, top_bottom)], view, (128, 128))
    assert close(rgb2[20, 64], RED) and close(rgb2[108, 64], BLUE)


def test_mask_covers_quad_and_background():
    # margin 0.25 -> the quad covers exactly the central 64x64 of a 128x128 render
    v, f, uv = grid(-1, 1, -1, 1)
    view = orbit_view(v, 0.0, size=(128, 128), margin=0.25)
    rgb, mask = render_meshes([(v, f, uv, solid(RED))], view, (128, 128), background=(10, 20, 30))
    expected = np.zeros((128, 128), dtype=bool)
    expected[32:96, 32:96] = True
    assert np.array_equal(mask, expected), np.argwhere(mask != expected)[:5]
    assert np.all(rgb[~mask] == (10, 20, 30))
    assert np.all(np.abs(rgb[mask].astype(int) - RED) <= 1)


def test_orbit_view_fits_non_square_frame():
    v, f, uv = grid(-0.3, 0.3, -0.1, 0.1)  # wide
    for size in [(200, 100), (100, 200)]:
        _, mask = render_meshes([(v, f, uv, solid(RED))], orbit_view(v, 0.0, size=size, margin=0.1), size)
        rows, cols = np.nonzero(mask)
        w, h = size
        assert rows.min() >= 0.1 * h - 1 and rows.max() <= 0.9 * h + 1
        assert cols.min() >= 0.1 * w - 1 and cols.max() <= 0.9 * w + 1
        # fits along the limiting axis, square pixels: width / height of the quad is 3
        width, height = cols.max() - cols.min() + 1, rows.max() - rows.min() + 1
        assert abs(width - 0.8 * w) <= 2
        assert abs(height - width / 3.0) <= 1.5


def test_orbit_yaw_shows_subjects_left():
    # a quad on the +x side facing +x (the subject's left cheek) is seen from positive yaw
    verts = np.array([[0.1, -0.1, 0.1], [0.1, -0.1, -0.1], [0.1, 0.1, -0.1], [0.1, 0.1, 0.1]])
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    uv = np.array([[0, 1], [1, 1], [1, 0], [0, 0]], dtype=float)
    _, mask_front = render_meshes([(verts, faces, uv, solid(GREEN))], orbit_view(verts, 0.0), (64, 64))
    _, mask_side = render_meshes([(verts, faces, uv, solid(GREEN))], orbit_view(verts, 60.0), (64, 64))
    assert mask_front.sum() < 0.05 * 64 * 64  # edge-on
    assert mask_side.sum() > 0.3 * 64 * 64


def rot(axis, deg):
    a = np.radians(deg)
    c, s = np.cos(a), np.sin(a)
    return {
        "x": np.array([[1, 0, 0], [0, c, -s], [0, s, c]]),
        "y": np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]),
        "z": np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]),
    }[axis]


def test_image_view_puts_vertex_at_expected_pixel():
    w, h = 320, 240
    pose = Pose(rotation=rot("y", 25) @ rot("z", 10), scale=900.0, translation=np.array([150.0, -110.0, 40.0]))
    for p in [np.array([0.0, 0.0, 0.0]), np.array([0.05, 0.03, 0.02]), np.array([-0.08, -0.06, 0.01])]:
        # a small square centred on p, facing the camera
        cam = pose.to_camera(p[None])[0]
        x_px, y_px = cam[0], -cam[1]
        r = 0.004
        quad_cam = cam + np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]]) * (r * pose.scale)
        quad = pose.to_model(quad_cam)
        faces = np.array([[0, 1, 2], [0, 2, 3]])
        uv = np.array([[0, 1], [1, 1], [1, 0], [0, 0]], dtype=float)
        _, mask = render_meshes([(quad, faces, uv, solid(RED))], image_view(pose, (w, h)), (w, h))
        assert mask.shape == (h, w)
        rows, cols = np.nonzero(mask)
        assert len(rows) > 0
        # pixel j spans [j, j+1): its centre is j + 0.5
        assert abs(cols.mean() + 0.5 - x_px) < 1.0, (cols.mean(), x_px)
        assert abs(rows.mean() + 0.5 - y_px) < 1.0, (rows.mean(), y_px)
        # extent matches the scaled size (2 r s = 7.2 px)
        assert abs((cols.max() - cols.min() + 1) - 2 * r * pose.scale) <= 1.5


def test_image_view_exact_pixel_overlay():
    # identity rotation, 100 px / m: a quad from model (0.1, -0.2) to (0.3, -0.1) covers
    # x in [10, 30) and y_px in [10, 20) exactly
    w, h = 40, 30
    pose = Pose(rotation=np.eye(3), scale=100.0, translation=np.zeros(3))
    v, f, uv = grid(0.1, 0.3, -0.2, -0.1)
    img = np.zeros((10, 20, 3), dtype=np.uint8)
    img[..., 0] = np.arange(20)[None, :] * 12  # red ramp left -> right, one texel per pixel
    img[..., 2] = np.arange(10)[:, None] * 25  # blue ramp top -> bottom
    rgb, mask = render_meshes([(v, f, uv, img)], image_view(pose, (w, h)), (w, h), samples=1)
    expected = np.zeros((h, w), dtype=bool)
    expected[10:20, 10:30] = True
    assert np.array_equal(mask, expected)
    assert np.all(np.abs(rgb[10:20, 10:30].astype(int) - img.astype(int)) <= 1)


def test_depth_test_nearer_quad_occludes():
    w, h = 64, 64
    pose = Pose(rotation=np.eye(3), scale=100.0, translation=np.array([32.0, -32.0, 0.0]))
    far = grid(-0.2, 0.2, -0.2, 0.2, z=-0.05)
    near = grid(-0.1, 0.1, -0.1, 0.1, z=0.05)  # larger camera z = closer
    far_mesh = (*far, solid(RED))
    near_mesh = (*near, solid(GREEN))
    for order in ([far_mesh, near_mesh], [near_mesh, far_mesh]):
        rgb, mask = render_meshes(order, image_view(pose, (w, h)), (w, h))
        assert close(rgb[32, 32], GREEN), rgb[32, 32]
        assert close(rgb[32, 16], RED), rgb[32, 16]
        assert close(rgb[2, 2], (255, 255, 255))
        assert mask[32, 16] and not mask[2, 2]
    # the same in an orbit view, and from behind the order flips
    verts = np.concatenate([far[0], near[0]])
    rgb, _ = render_meshes([far_mesh, near_mesh], orbit_view(verts, 0.0), (64, 64))
    assert close(rgb[32, 32], GREEN)
    rgb, _ = render_meshes([near_mesh, far_mesh], orbit_view(verts, 180.0), (64, 64))
    assert close(rgb[32, 32], RED)


def test_lambert_shading_two_sided():
    v, f, uv = grid(-0.1, 0.1, -0.1, 0.1)
    white = solid((255, 255, 255))
    # light from front-top: n . l = 1 / sqrt(1.25)
    expected = 255 * (render.AMBIENT + render.DIFFUSE / np.sqrt(1.25))
    for yaw in (0.0, 180.0):
        rgb, _ = render_meshes([(v, f, uv, white)], orbit_view(v, yaw), (64, 64), background=(0, 0, 0), shading="lambert")
        assert abs(int(rgb[32, 32, 0]) - expected) <= 3, (yaw, rgb[32, 32])
    rgb, _ = render_meshes([(v, f, uv, white)], orbit_view(v, 0.0), (64, 64), shading="unlit")
    assert np.all(rgb[32, 32] == 255)
    with pytest.raises(ValueError):
        render_meshes([(v, f, uv, white)], orbit_view(v, 0.0), (64, 64), shading="phong")


def sphere(center, radius, n=12):
    th, ph = np.meshgrid(np.linspace(0, np.pi, n + 1), np.linspace(0, 2 * np.pi, 2 * n + 1), indexing="ij")
    verts = np.stack([np.sin(th) * np.sin(ph), np.cos(th), np.sin(th) * np.cos(ph)], axis=-1).reshape(-1, 3)
    uv = np.stack([ph / (2 * np.pi), th / np.pi], axis=-1).reshape(-1, 2)
    faces = []
    cols = 2 * n + 1
    for i in range(n):
        for j in range(2 * n):
            a, b, c, d = i * cols + j, i * cols + j + 1, (i + 1) * cols + j, (i + 1) * cols + j + 1
            faces += [(a, c, d), (a, d, b)]
    return center + radius * verts, np.array(faces), uv


def fake_avatar():
    # a front half-sphere "face" with two eyeballs just behind its surface
    v, f, uv = sphere(np.zeros(3), 0.09, n=16)
    keep = v[:, 2] >= -0.02
    idx = -np.ones(len(v), dtype=int)
    idx[keep] = np.arange(keep.sum())
    f = idx[f]
    f = f[(f >= 0).all(axis=1)]
    v, uv = v[keep], uv[keep]
    tex = np.zeros((64, 64, 3), dtype=np.uint8)
    tex[:] = (230, 180, 150)
    tex[::8] = (120, 60, 40)
    eyes = []
    for side, x in (("left", 0.03), ("right", -0.03)):
        c = np.array([x, 0.02, 0.07])
        ev, ef, euv = sphere(c, 0.012)
        etex = np.full((16, 16, 3), 250, dtype=np.uint8)
        etex[6:10] = (40, 80, 160)
        eyes.append(Eyeball(side=side, center=c, radius=0.012, vertices=ev, faces=ef, uv=euv, texture=etex))
    image = np.full((300, 200, 3), 128, dtype=np.uint8)
    pose = Pose(rotation=np.eye(3), scale=1000.0, translation=np.array([100.0, -150.0, 0.0]))
    return Avatar(
        name="test",
        vertices=v,
        faces=f,
        texture=Texture(uv=uv, image=tex),
        eyeballs=tuple(eyes),
        camera=pose,
        input_image=image,
        landmarks68=np.zeros((68, 2)),
        landmarks478=np.zeros((478, 2)),
    )


def test_render_avatar_overlays_input_image():
    av = fake_avatar()
    w, h = 200, 300
    rgb, mask = render_avatar(av, image_view(av.camera, (w, h)), (w, h), shading="unlit")
    assert rgb.shape == (h, w, 3)
    rows, cols = np.nonzero(mask)
    # the sphere of radius 0.09 m * 1000 px/m centred at (100, 150)
    assert abs(cols.mean() + 0.5 - 100) < 1 and abs(rows.mean() + 0.5 - 150) < 1
    assert abs((cols.max() - cols.min() + 1) - 180) <= 2
    assert mask.sum() == pytest.approx(np.pi * 90**2, rel=0.03)


def test_make_preview_shape():
    av = fake_avatar()
    out = make_preview(av, height=256)
    gap = max(4, 256 // 64)
    expected_w = round(200 * 256 / 300) + 2 * 256 + 2 * gap
    assert out.dtype == np.uint8 and out.shape == (256, expected_w, 3)
    front = out[:, 171 + gap : 171 + gap + 256]
    three_quarter = out[:, 171 + 2 * gap + 256 :]
    for panel in (front, three_quarter):
        bg = np.all(panel == render.PREVIEW_BACKGROUND, axis=-1)
        assert 0.2 < (~bg).mean() < 0.9  # the head is there and fits
        assert bg[0].all() and bg[-1].all()
    assert not np.array_equal(front, three_quarter)
    assert np.all(out[:, 171 : 171 + gap] == 255)  # the gap


def test_context_is_cached():
    assert get_context() is get_context()


def test_render_from_another_thread():
    import threading

    v, f, uv = grid(-0.1, 0.1, -0.1, 0.1)
    out = {}

    def work():
        out["rgb"], _ = render_meshes([(v, f, uv, solid(GREEN))], orbit_view(v, 0.0), (32, 32))

    t = threading.Thread(target=work)
    t.start()
    t.join()
    assert close(out["rgb"][16, 16], GREEN)


def test_unavailable_is_reported(monkeypatch):
    import moderngl

    def fail(**kwargs):
        raise Exception(f"no display for {kwargs.get('backend', 'default')}")

    monkeypatch.setattr(render, "_ctx", None)
    monkeypatch.setattr(render, "_ctx_error", None)
    monkeypatch.setattr(moderngl, "create_context", fail)
    with pytest.raises(RenderUnavailable, match="EGL standalone.*no display for egl.*default standalone"):
        get_context()
    with pytest.raises(RenderUnavailable):  # remembered, fails fast
        render_meshes([], np.eye(4), (8, 8))
    assert isinstance(RenderUnavailable("x"), RuntimeError)


def test_render_speed_512():
    import time

    av = fake_avatar()
    view = orbit_view(av.vertices, 0.0, size=(512, 512))
    render_avatar(av, view, (512, 512))  # warm-up (shader compile)
    t = time.perf_counter()
    for _ in range(3):
        render_avatar(av, view, (512, 512), shading="lambert")
    dt = (time.perf_counter() - t) / 3
    assert dt < 1.0, dt  # generous: the target is well under 0.1 s; shared CI machines vary
