"""Tests for toonface.io.image: every input is generated in tmp_path with Pillow/numpy."""
from __future__ import annotations

import io
import os
import struct
import zlib

import numpy as np
import pytest
from PIL import Image

from toonface.errors import InputNotFoundError, InvalidImageError, OutputError
from toonface.io import image as io_image
from toonface.io.image import load_image, save_png_atomic

RNG = np.random.default_rng(1234)


def _noise(h, w, c=3):
    return RNG.integers(0, 256, size=(h, w, c), dtype=np.uint8)


def _save(img: Image.Image, path, **kw):
    img.save(path, **kw)
    return path


def _assert_rgb(li, w, h):
    assert li.pixels.dtype == np.uint8
    assert li.pixels.shape == (h, w, 3)
    assert li.pixels.flags.c_contiguous
    assert li.size == (w, h)


# --------------------------------------------------------------------------- modes


def test_rgb_png_roundtrip_exact(tmp_path):
    arr = _noise(40, 50)
    p = _save(Image.fromarray(arr), tmp_path / "rgb.png")
    li = load_image(p)
    _assert_rgb(li, 50, 40)
    np.testing.assert_array_equal(li.pixels, arr)
    assert li.source == str(p)
    assert li.original_size == (50, 40)
    assert li.scale == 1.0
    assert li.warnings == ()


def test_str_path_accepted(tmp_path):
    arr = _noise(32, 32)
    p = _save(Image.fromarray(arr), tmp_path / "s.png")
    np.testing.assert_array_equal(load_image(str(p)).pixels, arr)


def test_gray_L(tmp_path):
    g = np.tile(np.arange(64, dtype=np.uint8) * 4, (40, 1))
    p = _save(Image.fromarray(g, "L"), tmp_path / "gray.png")
    li = load_image(p)
    _assert_rgb(li, 64, 40)
    for c in range(3):
        np.testing.assert_array_equal(li.pixels[:, :, c], g)


def test_mode_1_bilevel(tmp_path):
    img = Image.new("1", (40, 40), 0)
    img.paste(1, (0, 0, 20, 40))
    p = _save(img, tmp_path / "bw.png")
    li = load_image(p)
    assert (li.pixels[:, :20] == 255).all()
    assert (li.pixels[:, 20:] == 0).all()


def test_LA_flattened_over_white(tmp_path):
    la = np.zeros((40, 40, 2), np.uint8)
    la[:, :, 0] = 0
    la[:, :, 1] = 128
    la[:, :10, 1] = 255  # opaque black strip
    la[:, 30:, 1] = 0  # fully transparent strip
    p = _save(Image.fromarray(la, "LA"), tmp_path / "la.png")
    li = load_image(p)
    assert (li.pixels[:, :10] == 0).all()
    assert (li.pixels[:, 30:] == 255).all()
    assert np.all(np.abs(li.pixels[:, 15].astype(int) - 127) <= 1)
    assert any("alpha" in w for w in li.warnings)


def test_rgba_flattened_over_white(tmp_path):
    rgba = np.zeros((40, 40, 4), np.uint8)
    rgba[..., 0] = 255  # red
    rgba[..., 3] = 128
    rgba[:, :10, 3] = 255
    rgba[:, 30:, 3] = 0
    p = _save(Image.fromarray(rgba, "RGBA"), tmp_path / "rgba.png")
    li = load_image(p)
    np.testing.assert_array_equal(li.pixels[5, 5], [255, 0, 0])
    np.testing.assert_array_equal(li.pixels[5, 35], [255, 255, 255])
    half = li.pixels[5, 20].astype(int)
    assert half[0] == 255 and abs(half[1] - 127) <= 1 and abs(half[2] - 127) <= 1
    assert any("alpha" in w and "flattened" in w for w in li.warnings)


def test_opaque_rgba_has_no_warning(tmp_path):
    rgba = np.dstack([_noise(32, 32), np.full((32, 32), 255, np.uint8)])
    p = _save(Image.fromarray(rgba, "RGBA"), tmp_path / "opaque.png")
    li = load_image(p)
    np.testing.assert_array_equal(li.pixels, rgba[..., :3])
    assert li.warnings == ()


def test_palette_png(tmp_path):
    img = Image.new("P", (40, 40), 1)
    img.putpalette([0, 0, 255, 10, 200, 30] + [0] * (256 * 3 - 6))
    img.paste(0, (0, 0, 20, 40))
    p = _save(img, tmp_path / "pal.png")
    li = load_image(p)
    np.testing.assert_array_equal(li.pixels[3, 3], [0, 0, 255])
    np.testing.assert_array_equal(li.pixels[3, 30], [10, 200, 30])
    assert li.warnings == ()


def test_palette_png_with_transparency(tmp_path):
    img = Image.new("P", (40, 40), 1)
    img.putpalette([0, 0, 0, 0, 0, 255] + [0] * (256 * 3 - 6))
    img.paste(0, (0, 0, 20, 40))  # index 0 is transparent
    p = _save(img, tmp_path / "paltrans.png", transparency=0)
    assert Image.open(p).info.get("transparency") is not None
    li = load_image(p)
    assert (li.pixels[:, :20] == 255).all()  # transparent -> white
    assert (li.pixels[:, 20:] == [0, 0, 255]).all()
    assert any("alpha" in w for w in li.warnings)


def test_rgb_png_with_colour_key_transparency(tmp_path):
    arr = np.zeros((32, 32, 3), np.uint8)
    arr[:, 16:] = [10, 20, 30]
    p = _save(Image.fromarray(arr), tmp_path / "tkey.png", transparency=(0, 0, 0))
    li = load_image(p)
    assert (li.pixels[:, :16] == 255).all()
    assert (li.pixels[:, 16:] == [10, 20, 30]).all()


def test_16bit_png_full_range(tmp_path):
    ramp = np.linspace(0, 65535, 64 * 64).round().astype(np.uint16).reshape(64, 64)
    p = _save(Image.fromarray(ramp), tmp_path / "deep.png")
    assert Image.open(p).mode.startswith("I")
    li = load_image(p)
    _assert_rgb(li, 64, 64)
    g = li.pixels[:, :, 0]
    assert g.min() == 0 and g.max() == 255
    expected = np.rint(ramp / 257.0).astype(np.uint8)
    np.testing.assert_array_equal(g, expected)
    # a mid value is mid grey, not clipped to white as a naive convert("L") would do
    assert abs(int(g.ravel()[len(g.ravel()) // 2]) - 128) <= 1


def test_mode_I_values_within_16bit(tmp_path):
    vals = np.full((40, 40), 32896, np.int32)  # 128 * 257
    vals[:, :20] = 65535
    img = Image.fromarray(vals, "I")
    li = load_image(img)
    assert (li.pixels[:, :20] == 255).all()
    assert (li.pixels[:, 20:] == 128).all()


def test_mode_I_32bit_tiff_stretched_by_range(tmp_path):
    vals = np.zeros((40, 40), np.int32)
    vals[:, 20:] = 200000
    vals[:, 10:20] = 100000
    p = _save(Image.fromarray(vals, "I"), tmp_path / "deep32.tif")
    li = load_image(p)
    assert (li.pixels[:, :10] == 0).all()
    assert (li.pixels[:, 10:20] == 128).all()
    assert (li.pixels[:, 20:] == 255).all()


def test_mode_F_float_tiff(tmp_path):
    f = np.tile(np.linspace(0, 1, 40, dtype=np.float32), (40, 1))
    p = _save(Image.fromarray(f, "F"), tmp_path / "float.tif")
    assert Image.open(p).mode == "F"
    li = load_image(p)
    np.testing.assert_array_equal(li.pixels[:, :, 1], np.rint(f * 255).astype(np.uint8))


def test_cmyk_jpeg(tmp_path):
    img = Image.new("CMYK", (48, 48), (0, 255, 255, 0))  # pure red
    img.paste((255, 0, 255, 0), (24, 0, 48, 48))  # pure green
    p = _save(img, tmp_path / "cmyk.jpg", quality=95)
    assert Image.open(p).mode == "CMYK"
    li = load_image(p)
    _assert_rgb(li, 48, 48)
    assert np.all(np.abs(li.pixels[20, 5].astype(int) - [255, 0, 0]) <= 12)
    assert np.all(np.abs(li.pixels[20, 40].astype(int) - [0, 255, 0]) <= 12)
    assert "converted from CMYK" in li.warnings


def test_ycbcr_image_input():
    rgb = np.zeros((40, 40, 3), np.uint8)
    rgb[:] = [200, 40, 60]
    ycc = Image.fromarray(rgb).convert("YCbCr")
    li = load_image(ycc)
    assert li.source == "<image>"
    assert np.all(np.abs(li.pixels.astype(int) - [200, 40, 60]) <= 3)


def test_multiframe_tiff_uses_first_frame(tmp_path):
    first = Image.new("RGB", (40, 40), (255, 0, 0))
    second = Image.new("RGB", (40, 40), (0, 255, 0))
    p = tmp_path / "multi.tif"
    first.save(p, save_all=True, append_images=[second])
    assert Image.open(p).n_frames == 2
    li = load_image(p)
    assert (li.pixels == [255, 0, 0]).all()
    assert any("2 frames" in w for w in li.warnings)


def test_embedded_srgb_icc_profile_keeps_colours(tmp_path):
    from PIL import ImageCms

    icc = ImageCms.ImageCmsProfile(ImageCms.createProfile("sRGB")).tobytes()
    arr = np.zeros((32, 32, 3), np.uint8)
    arr[:] = [30, 120, 220]
    p = _save(Image.fromarray(arr), tmp_path / "icc.png", icc_profile=icc)
    li = load_image(p)
    assert np.all(np.abs(li.pixels.astype(int) - [30, 120, 220]) <= 2)
    assert li.warnings == ()


# --------------------------------------------------------------------------- EXIF


def _landscape_with_marker():
    arr = np.zeros((40, 60, 3), np.uint8)  # 60 wide, 40 high
    arr[:10, :10] = [255, 0, 0]  # red block at stored top-left
    arr[30:, 50:] = [0, 0, 255]  # blue block at stored bottom-right
    return arr


@pytest.mark.parametrize("fmt", ["png", "jpg"])
def test_exif_orientation_6_rotates_to_portrait(tmp_path, fmt):
    img = Image.fromarray(_landscape_with_marker())
    exif = Image.Exif()
    exif[0x0112] = 6  # rotate 90 degrees clockwise to display
    p = _save(img, tmp_path / f"rot.{fmt}", exif=exif.tobytes(), **({"quality": 95} if fmt == "jpg" else {}))
    li = load_image(p)
    _assert_rgb(li, 40, 60)  # now portrait
    assert li.original_size == (40, 60)
    tol = 0 if fmt == "png" else 40
    # clockwise rotation: stored top-left -> displayed top-right, bottom-right -> bottom-left
    assert np.all(np.abs(li.pixels[3, 36].astype(int) - [255, 0, 0]) <= tol)
    assert np.all(np.abs(li.pixels[56, 3].astype(int) - [0, 0, 255]) <= tol)
    assert np.all(li.pixels[3, 3] <= tol)


def test_exif_orientation_3_rotates_180(tmp_path):
    img = Image.fromarray(_landscape_with_marker())
    exif = Image.Exif()
    exif[0x0112] = 3
    p = _save(img, tmp_path / "rot180.png", exif=exif.tobytes())
    li = load_image(p)
    _assert_rgb(li, 60, 40)
    np.testing.assert_array_equal(li.pixels[36, 56], [255, 0, 0])
    np.testing.assert_array_equal(li.pixels[3, 3], [0, 0, 255])


# --------------------------------------------------------------------------- path errors


def test_missing_path(tmp_path):
    p = tmp_path / "nope.jpg"
    with pytest.raises(InputNotFoundError, match="nope.jpg"):
        load_image(p)


def test_directory_path(tmp_path):
    d = tmp_path / "photos.png"
    d.mkdir()
    with pytest.raises(InputNotFoundError, match="photos.png") as ei:
        load_image(d)
    assert "directory" in str(ei.value)


@pytest.mark.skipif(hasattr(os, "geteuid") and os.geteuid() == 0, reason="root ignores permissions")
def test_permission_denied(tmp_path):
    p = _save(Image.fromarray(_noise(32, 32)), tmp_path / "secret.png")
    p.chmod(0)
    try:
        with pytest.raises(InputNotFoundError, match="secret.png") as ei:
            load_image(p)
        assert "permission" in str(ei.value)
    finally:
        p.chmod(0o644)


def test_permission_denied_mapped(tmp_path, monkeypatch):
    """Simulated EACCES (works even as root)."""
    p = _save(Image.fromarray(_noise(32, 32)), tmp_path / "locked.png")
    real_open = open

    def fake_open(path, *a, **k):
        if os.fspath(path) == str(p):
            raise PermissionError(13, "Permission denied", str(p))
        return real_open(path, *a, **k)

    monkeypatch.setattr("builtins.open", fake_open)
    with pytest.raises(InputNotFoundError, match="locked.png") as ei:
        load_image(p)
    assert "permission denied" in str(ei.value)


# --------------------------------------------------------------------------- bad content


def test_empty_file(tmp_path):
    p = tmp_path / "x.jpg"
    p.write_bytes(b"")
    with pytest.raises(InvalidImageError, match="x.jpg") as ei:
        load_image(p)
    assert "file is empty" in str(ei.value)


def test_text_file_named_jpg(tmp_path):
    p = tmp_path / "notes.jpg"
    p.write_text("these are my notes, not a picture\n" * 20)
    with pytest.raises(InvalidImageError, match="notes.jpg") as ei:
        load_image(p)
    assert "not an image file" in str(ei.value)


def test_random_bytes_file(tmp_path):
    p = tmp_path / "noise.bin"
    p.write_bytes(RNG.integers(0, 256, 4096, dtype=np.uint8).tobytes())
    with pytest.raises(InvalidImageError, match="noise.bin"):
        load_image(p)


def _truncate_half(path):
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


def test_truncated_jpeg(tmp_path):
    p = _save(Image.fromarray(_noise(200, 200)), tmp_path / "cut.jpg", quality=90)
    _truncate_half(p)
    with pytest.raises(InvalidImageError, match="cut.jpg") as ei:
        load_image(p)
    assert "truncated or corrupt" in str(ei.value)


def test_truncated_png(tmp_path):
    p = _save(Image.fromarray(_noise(200, 200)), tmp_path / "cut.png")
    _truncate_half(p)
    with pytest.raises(InvalidImageError, match="cut.png") as ei:
        load_image(p)
    assert "truncated or corrupt" in str(ei.value)


def test_truncated_png_header_only(tmp_path):
    p = _save(Image.fromarray(_noise(64, 64)), tmp_path / "head.png")
    p.write_bytes(p.read_bytes()[:20])
    with pytest.raises(InvalidImageError, match="head.png"):
        load_image(p)


def test_truncation_tolerance_not_enabled_globally(tmp_path):
    from PIL import ImageFile

    p = _save(Image.fromarray(_noise(200, 200)), tmp_path / "cut2.jpg")
    _truncate_half(p)
    with pytest.raises(InvalidImageError):
        load_image(p)
    assert ImageFile.LOAD_TRUNCATED_IMAGES is False


def _png_with_header_size(w, h):
    """A real small PNG whose IHDR claims (w, h), CRC fixed so the header parses."""
    buf = io.BytesIO()
    Image.new("L", (8, 8)).save(buf, format="PNG")
    data = bytearray(buf.getvalue())
    assert data[12:16] == b"IHDR"
    data[16:24] = struct.pack(">II", w, h)
    data[29:33] = struct.pack(">I", zlib.crc32(bytes(data[12:29])) & 0xFFFFFFFF)
    return bytes(data)


def test_decompression_bomb_refused(tmp_path):
    p = tmp_path / "bomb.png"
    p.write_bytes(_png_with_header_size(20000, 20000))  # 400 MP
    before = Image.MAX_IMAGE_PIXELS
    with pytest.raises(InvalidImageError, match="bomb.png") as ei:
        load_image(p)
    assert "too large" in str(ei.value)
    assert Image.MAX_IMAGE_PIXELS == before  # global limit restored


def test_pixel_limit_applies_between_pillow_default_and_ours(tmp_path, monkeypatch):
    monkeypatch.setattr(io_image, "MAX_PIXELS", 50_000)
    p = _save(Image.fromarray(_noise(100, 600)), tmp_path / "big.png")  # 60 000 px
    with pytest.raises(InvalidImageError, match="big.png"):
        load_image(p)
    with pytest.raises(InvalidImageError, match="too large"):
        load_image(np.zeros((100, 600, 3), np.uint8))


def test_pixel_limit_above_pillow_default_is_not_a_bomb(tmp_path):
    """A header between Pillow's 89 MP default and 200 MP is not refused as a bomb."""
    p = tmp_path / "tall.png"
    p.write_bytes(_png_with_header_size(10000, 10000))  # 100 MP, no real data
    with pytest.raises(InvalidImageError, match="tall.png") as ei:
        load_image(p)
    assert "too large" not in str(ei.value)


def test_zero_size_image():
    with pytest.raises(InvalidImageError, match="zero size"):
        load_image(Image.new("RGB", (0, 10)))
    with pytest.raises(InvalidImageError, match="<array>"):
        load_image(np.zeros((0, 40, 3), np.uint8))


def test_tiny_image(tmp_path):
    p = _save(Image.fromarray(_noise(20, 100)), tmp_path / "tiny.png")
    with pytest.raises(InvalidImageError, match="tiny.png") as ei:
        load_image(p)
    assert "image too small" in str(ei.value)


def test_exactly_min_side_ok(tmp_path):
    p = _save(Image.fromarray(_noise(32, 32)), tmp_path / "edge.png")
    assert load_image(p).size == (32, 32)


# --------------------------------------------------------------------------- downscaling


def test_huge_image_downscaled(tmp_path):
    arr = np.zeros((300, 5000, 3), np.uint8)
    arr[:, 2500:] = [0, 255, 0]
    p = _save(Image.fromarray(arr), tmp_path / "wide.png")
    li = load_image(p)
    _assert_rgb(li, 2048, 123)
    assert li.original_size == (5000, 300)
    assert li.scale == pytest.approx(2048 / 5000)
    assert "downscaled from 5000x300 to 2048x123" in li.warnings
    np.testing.assert_array_equal(li.pixels[60, 100], [0, 0, 0])
    np.testing.assert_array_equal(li.pixels[60, 1900], [0, 255, 0])


def test_huge_portrait_custom_max_side():
    arr = np.full((3000, 400, 3), 77, np.uint8)
    li = load_image(arr, max_side=1000)
    _assert_rgb(li, 133, 1000)
    assert li.scale == pytest.approx(1000 / 3000)
    assert (li.pixels == 77).all()  # LANCZOS keeps flat areas flat
    assert any("downscaled from 400x3000 to 133x1000" in w for w in li.warnings)


def test_downscale_example_from_docs():
    li = load_image(np.zeros((4000, 6000, 3), np.uint8))
    assert li.size == (2048, 1365)
    assert "downscaled from 6000x4000 to 2048x1365" in li.warnings


def test_exif_then_downscale_original_size(tmp_path):
    img = Image.fromarray(np.zeros((100, 3000, 3), np.uint8))
    exif = Image.Exif()
    exif[0x0112] = 6
    p = _save(img, tmp_path / "rotbig.png", exif=exif.tobytes())
    li = load_image(p)
    assert li.original_size == (100, 3000)  # after rotation, before downscale
    assert li.size == (68, 2048)


# --------------------------------------------------------------------------- other sources


def test_bytes_input():
    arr = _noise(40, 48)
    buf = io.BytesIO()
    Image.fromarray(arr).save(buf, format="PNG")
    li = load_image(buf.getvalue())
    assert li.source == "<bytes>"
    np.testing.assert_array_equal(li.pixels, arr)
    np.testing.assert_array_equal(load_image(bytearray(buf.getvalue())).pixels, arr)


def test_bad_bytes():
    with pytest.raises(InvalidImageError, match="<bytes>.*empty"):
        load_image(b"")
    with pytest.raises(InvalidImageError, match="<bytes>.*not an image"):
        load_image(b"hello world, definitely not an image")


def test_numpy_uint8_rgb_not_aliased():
    arr = _noise(40, 40)
    li = load_image(arr)
    assert li.source == "<array>"
    np.testing.assert_array_equal(li.pixels, arr)
    arr[0, 0] = [1, 2, 3]
    li.pixels[1, 1] = [9, 9, 9]
    assert not np.shares_memory(arr, li.pixels)


def test_numpy_gray_and_single_channel():
    g = np.arange(40 * 40, dtype=np.uint32).reshape(40, 40) % 256
    g = g.astype(np.uint8)
    for a in (g, g[:, :, None]):
        li = load_image(a)
        np.testing.assert_array_equal(li.pixels, np.dstack([g, g, g]))


def test_numpy_uint16():
    a = np.zeros((40, 40, 3), np.uint16)
    a[..., 0] = 65535
    a[..., 1] = 32896
    li = load_image(a)
    assert (li.pixels[..., 0] == 255).all()
    assert (li.pixels[..., 1] == 128).all()
    assert (li.pixels[..., 2] == 0).all()


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_numpy_float(dtype):
    a = np.zeros((40, 40, 3), dtype)
    a[..., 0] = 1.0
    a[..., 1] = 0.5
    li = load_image(a)
    assert (li.pixels[..., 0] == 255).all()
    assert (li.pixels[..., 1] == 128).all()
    assert (li.pixels[..., 2] == 0).all()


def test_numpy_float_out_of_range_and_nan():
    with pytest.raises(InvalidImageError, match=r"<array>.*\[0, 1\]"):
        load_image(np.full((40, 40, 3), 2.0))
    a = np.zeros((40, 40), np.float32)
    a[0, 0] = np.nan
    with pytest.raises(InvalidImageError, match="NaN"):
        load_image(a)


def test_numpy_rgba_flattened_and_bool():
    a = np.zeros((40, 40, 4), np.uint8)
    a[..., 2] = 255
    a[:, :20, 3] = 255
    li = load_image(a)
    assert (li.pixels[:, :20] == [0, 0, 255]).all()
    assert (li.pixels[:, 20:] == 255).all()
    assert any("alpha" in w for w in li.warnings)
    b = np.zeros((40, 40), bool)
    b[:, :5] = True
    assert (load_image(b).pixels[:, :5] == 255).all()


def test_numpy_bad_shape_and_dtype():
    with pytest.raises(InvalidImageError, match="shape"):
        load_image(np.zeros((40, 40, 2), np.uint8))
    with pytest.raises(InvalidImageError, match="dtype"):
        load_image(np.zeros((40, 40, 3), np.int64))


def test_pil_image_input_and_lazy_file(tmp_path):
    arr = _noise(40, 40)
    p = _save(Image.fromarray(arr), tmp_path / "lazy.png")
    with Image.open(p) as im:
        li = load_image(im)
    np.testing.assert_array_equal(li.pixels, arr)


def test_unsupported_type():
    with pytest.raises(TypeError):
        load_image(12345)


# --------------------------------------------------------------------------- save_png_atomic


def test_save_png_atomic_roundtrip(tmp_path):
    arr = _noise(33, 47)
    out = tmp_path / "out.png"
    out.write_bytes(b"old content")
    save_png_atomic(out, arr)
    with Image.open(out) as im:
        np.testing.assert_array_equal(np.asarray(im), arr)
    assert sorted(os.listdir(tmp_path)) == ["out.png"]  # no temp file left behind


def test_save_png_atomic_bad_dir(tmp_path):
    with pytest.raises(OutputError, match="missing"):
        save_png_atomic(tmp_path / "missing" / "o.png", _noise(8, 8))
    with pytest.raises(ValueError):
        save_png_atomic(tmp_path / "o.png", np.zeros((8, 8, 3), np.float32))
