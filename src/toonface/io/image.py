"""Reading portraits into :class:`~toonface.types.LoadedImage` and writing PNGs safely.

``load_image`` accepts a path, encoded bytes, a PIL image or a numpy array and always
returns an RGB ``uint8`` image: EXIF orientation applied, any embedded ICC profile converted
to sRGB, alpha flattened over white, high bit depths scaled (not clipped) to 8 bit, and very
large images downscaled.  Every problem the user can act on becomes an
:class:`~toonface.errors.InputNotFoundError` or :class:`~toonface.errors.InvalidImageError`
whose message starts with the name of the input.
"""
from __future__ import annotations

import io
import os
import stat
import threading
import warnings
import zlib
from pathlib import Path
from typing import Union

import numpy as np
from PIL import Image, ImageOps, UnidentifiedImageError

from toonface.errors import InputNotFoundError, InvalidImageError
from toonface.io.files import atomic_write_bytes
from toonface.types import LoadedImage

__all__ = ["load_image", "encode_png", "save_png_atomic", "MAX_PIXELS", "MIN_SIDE", "MAX_DECODED_BYTES"]

#: Images with more pixels than this are refused as possible decompression bombs.
MAX_PIXELS = 200_000_000
#: Images whose shorter side is below this many pixels are refused.
MIN_SIDE = 32
#: Images whose decoded pixels would take more memory than this (Pillow's layout: 4 bytes a
#: pixel for colour, 1 for grey) are refused; JPEGs count at the reduced size they decode at.
MAX_DECODED_BYTES = 1 << 30

ImageSource = Union[str, os.PathLike, bytes, bytearray, memoryview, Image.Image, np.ndarray]

_BOMB_LOCK = threading.Lock()
_ALPHA_MODES = {"RGBA", "LA", "PA", "RGBa", "La"}
_DECODE_ERRORS = (OSError, SyntaxError, ValueError, EOFError, IndexError, TypeError,
                  zlib.error, MemoryError)


# --------------------------------------------------------------------------- public API


def load_image(src: ImageSource, *, max_side: int = 2048) -> LoadedImage:
    """Load ``src`` as an RGB ``uint8`` :class:`LoadedImage`.

    ``src`` may be a path (``str`` / ``os.PathLike``), encoded image bytes, a PIL image, or a
    numpy array shaped ``(h, w)``, ``(h, w, 3)`` or ``(h, w, 4)`` of ``uint8``, ``uint16``,
    ``bool`` or floats in ``[0, 1]``.  Images whose longest side exceeds ``max_side`` are
    downscaled (LANCZOS) so that the longest side equals ``max_side``.

    Raises :class:`InputNotFoundError` for a missing, directory or unreadable path and
    :class:`InvalidImageError` for empty, truncated, non-image, too large (more than
    :data:`MAX_PIXELS`) or too small (shorter side under :data:`MIN_SIDE`) inputs.
    """
    if isinstance(max_side, bool) or not isinstance(max_side, (int, np.integer)) or max_side < MIN_SIDE:
        raise ValueError(f"max_side must be a whole number of pixels, at least {MIN_SIDE}; got {max_side!r}")
    notes: list[str] = []
    if isinstance(src, np.ndarray):
        name = "<array>"
        rgb = _array_to_rgb(src, name, notes)
    elif isinstance(src, Image.Image):
        name = "<image>"
        rgb = _pil_to_rgb(_prepare_pil(src, name, notes), name, notes)
    elif isinstance(src, (bytes, bytearray, memoryview)):
        name = "<bytes>"
        rgb, original = _decode_bytes(bytes(src), name, notes, max_side)
        return _finish(rgb, name, max_side, notes, original)
    elif isinstance(src, (str, os.PathLike)):
        name = os.fspath(src)
        if isinstance(name, bytes):
            name = os.fsdecode(name)
        rgb, original = _decode_path(name, notes, max_side)
        return _finish(rgb, name, max_side, notes, original)
    else:
        raise TypeError(f"load_image: unsupported source type {type(src).__name__}")
    return _finish(rgb, name, max_side, notes)


# zlib level of every PNG written (textures, preview, stylized images): level 3 encodes the
# 1552 x 772 preview in 0.10 s instead of 0.23 s (PIL's default 6) and MakeHuman's 2048 x 2048
# atlas in 0.10 s instead of 0.17 s, for files 12 % and 44 % larger (527 -> 591 KiB, 195 ->
# 281 KiB; measured on the sample)
PNG_COMPRESS_LEVEL = 3


def encode_png(pixels: np.ndarray) -> bytes:
    """PNG bytes of an (h, w), (h, w, 3) or (h, w, 4) uint8 image, at :data:`PNG_COMPRESS_LEVEL`."""
    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(pixels)).save(buf, format="PNG", compress_level=PNG_COMPRESS_LEVEL)
    return buf.getvalue()


def save_png_atomic(path: Union[str, os.PathLike], rgb: np.ndarray) -> Path:
    """Write ``rgb`` ((h, w, 3) or (h, w) or (h, w, 4) ``uint8``) to ``path`` as a PNG atomically.

    Encoded in memory, then written with :func:`toonface.io.files.atomic_write_bytes`, so readers
    never see a half-written file.  Raises :class:`OutputError` naming ``path`` when it cannot
    be written.
    """
    dest = Path(path)
    arr = np.asarray(rgb)
    if arr.dtype != np.uint8 or not (arr.ndim == 2 or (arr.ndim == 3 and arr.shape[2] in (3, 4))):
        raise ValueError(f"{dest}: expected (h, w[, 3|4]) uint8 pixels, got {arr.shape} {arr.dtype}")
    return atomic_write_bytes(dest, encode_png(arr))


# --------------------------------------------------------------------------- decoding


_NOT_REGULAR = ((stat.S_ISFIFO, "a FIFO (named pipe)"), (stat.S_ISSOCK, "a socket"),
                (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"))


def _decode_path(name: str, notes: list[str], max_side: int) -> tuple[np.ndarray, tuple[int, int]]:
    """Open the file ``name`` and decode it to RGB, mapping OS errors to ours.  Only regular
    files are read: a FIFO would block forever, a device never ends."""
    if os.path.isdir(name):
        raise InputNotFoundError(f"{name}: is a directory, not an image file")
    try:
        mode = os.stat(name).st_mode
    except OSError:
        mode = stat.S_IFREG  # open() below says what is wrong
    for test, kind in _NOT_REGULAR:
        if test(mode):
            raise InputNotFoundError(f"{name}: is {kind}, not an image file")
    try:
        fh = open(name, "rb")
    except FileNotFoundError as exc:
        raise InputNotFoundError(f"{name}: no such file") from exc
    except PermissionError as exc:
        raise InputNotFoundError(f"{name}: permission denied") from exc
    except OSError as exc:
        raise InputNotFoundError(f"{name}: cannot open ({exc.strerror or exc})") from exc
    with fh:
        if os.fstat(fh.fileno()).st_size == 0:
            raise InvalidImageError(f"{name}: file is empty")
        return _decode_stream(fh, name, notes, max_side)


def _decode_bytes(data: bytes, name: str, notes: list[str], max_side: int) -> tuple[np.ndarray, tuple[int, int]]:
    """Decode encoded image ``data`` to RGB."""
    if not data:
        raise InvalidImageError(f"{name}: data is empty")
    return _decode_stream(io.BytesIO(data), name, notes, max_side)


def _decode_stream(fh, name: str, notes: list[str], max_side: int) -> tuple[np.ndarray, tuple[int, int]]:
    """Open, decode and convert an image from the binary file object ``fh``: (RGB pixels, the
    image's full size after EXIF orientation).  A large image is decoded with bounded memory:
    a JPEG at a reduced scale (``draft``), anything else reduced by an integer factor right
    after decoding, so that only one full-size copy ever exists (the pixels come out at least
    ``max_side`` long, for the LANCZOS downscale in :func:`_finish`)."""
    img = _open_guarded(fh, name)
    try:
        _check_pixel_count(img.size, name)
        full = img.size
        long_side = max(full)
        if img.format == "JPEG" and long_side > 2 * max_side:
            want = max(1, 2 * max_side * full[0] // long_side), max(1, 2 * max_side * full[1] // long_side)
            try:
                img.draft(img.mode, want)
            except (OSError, ValueError):
                pass
        _check_decoded_bytes(img, name)
        prepared = _prepare_pil(img, name, notes)
        if prepared.size != img.size and prepared.size == img.size[::-1]:
            full = full[::-1]  # EXIF turned it a quarter
        factor = max(prepared.size) // max_side
        if factor >= 2:
            try:
                reduced = prepared.reduce(factor)
            except (ValueError, OSError):
                reduced = prepared  # a mode reduce() does not take: downscaled from full size in _finish
            if reduced is not prepared:
                prepared.close()  # free the full-size pixels now, not when the caller is done
                img.close()
                prepared = reduced
        return _pil_to_rgb(prepared, name, notes), (int(full[0]), int(full[1]))
    finally:
        img.close()


def _check_decoded_bytes(img: Image.Image, name: str) -> None:
    """Refuse an image whose decoded pixels would exceed :data:`MAX_DECODED_BYTES`."""
    w, h = img.size
    per_pixel = 1 if img.mode in ("1", "L", "P") else 2 if img.mode.startswith("I;16") else 4
    need = w * h * per_pixel
    if need > MAX_DECODED_BYTES:
        raise InvalidImageError(f"{name}: image is too large to decode ({w}x{h} {img.mode} needs "
                                f"{need / 2**20:.0f} MiB; limit {MAX_DECODED_BYTES / 2**20:.0f} MiB)")


def _open_guarded(fh, name: str) -> Image.Image:
    """``Image.open`` with the decompression-bomb limit set to :data:`MAX_PIXELS`.

    The global ``Image.MAX_IMAGE_PIXELS`` is changed only for the duration of the call (under
    a lock) and restored afterwards; Pillow's bomb warning is turned into an error.
    """
    with _BOMB_LOCK:
        saved = Image.MAX_IMAGE_PIXELS
        Image.MAX_IMAGE_PIXELS = MAX_PIXELS
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("error", Image.DecompressionBombWarning)
                img = Image.open(fh)
        except (Image.DecompressionBombError, Image.DecompressionBombWarning) as exc:
            raise InvalidImageError(f"{name}: image is too large to decode safely ({exc})") from exc
        except UnidentifiedImageError as exc:
            raise InvalidImageError(f"{name}: not an image file Pillow can read") from exc
        except _DECODE_ERRORS as exc:
            raise InvalidImageError(f"{name}: corrupt image header ({exc})") from exc
        finally:
            Image.MAX_IMAGE_PIXELS = saved
    return img


def _prepare_pil(img: Image.Image, name: str, notes: list[str]) -> Image.Image:
    """Check size, pick the first frame, decode fully and apply EXIF orientation."""
    _check_pixel_count(img.size, name)
    frames = getattr(img, "n_frames", 1) or 1
    try:
        if frames > 1:
            img.seek(0)
            notes.append(f"image has {frames} frames; using the first")
        img.load()
    except _DECODE_ERRORS as exc:
        raise InvalidImageError(f"{name}: truncated or corrupt image data ({exc})") from exc
    return _exif_transpose(img, notes)


def _exif_transpose(img: Image.Image, notes: list[str]) -> Image.Image:
    """Return ``img`` rotated/flipped as its EXIF orientation tag says (unchanged if none)."""
    try:
        if img.getexif().get(0x0112, 1) not in (2, 3, 4, 5, 6, 7, 8):
            return img  # upright: exif_transpose would return a full copy (memory)
        out = ImageOps.exif_transpose(img)
    except Exception as exc:  # broken EXIF must not make a good image unreadable
        notes.append(f"ignored unreadable EXIF orientation ({exc})")
        return img
    return img if out is None else out


def _check_pixel_count(size: tuple[int, int], name: str) -> None:
    """Refuse images above :data:`MAX_PIXELS` (possible decompression bombs)."""
    w, h = size
    if w * h > MAX_PIXELS:
        raise InvalidImageError(
            f"{name}: image is too large ({w}x{h} = {w * h / 1e6:.0f} megapixels, "
            f"limit {MAX_PIXELS / 1e6:.0f})")


# --------------------------------------------------------------------------- conversion


def _pil_to_rgb(img: Image.Image, name: str, notes: list[str]) -> np.ndarray:
    """Convert a decoded PIL image of any mode to an (h, w, 3) uint8 sRGB array."""
    w, h = img.size
    if w == 0 or h == 0:
        raise InvalidImageError(f"{name}: image has zero size ({w}x{h})")
    mode = img.mode
    if mode.startswith("I") or mode == "F":
        return _gray_to_rgb(_scale_high_depth(np.asarray(img), mode))
    if mode == "CMYK":
        notes.append("converted from CMYK")
    img = _icc_to_srgb(img, notes)
    if mode in _ALPHA_MODES or "transparency" in img.info:
        return _flatten_rgba(np.asarray(img.convert("RGBA")), notes)
    if mode == "1":
        img = img.convert("L")
    try:
        rgb = img.convert("RGB")
    except (ValueError, OSError) as exc:
        raise InvalidImageError(f"{name}: unsupported image mode {mode!r} ({exc})") from exc
    return np.asarray(rgb)


def _icc_to_srgb(img: Image.Image, notes: list[str]) -> Image.Image:
    """Convert ``img`` from its embedded ICC profile to sRGB RGB(A), if it has one."""
    icc = img.info.get("icc_profile")
    if not icc or img.mode not in ("RGB", "RGBA", "CMYK", "L", "LA"):
        return img
    try:
        from PIL import ImageCms

        src_profile = ImageCms.ImageCmsProfile(io.BytesIO(icc))
        out_mode = "RGBA" if img.mode in ("RGBA", "LA") else "RGB"
        out = ImageCms.profileToProfile(img, src_profile, ImageCms.createProfile("sRGB"),
                                        outputMode=out_mode)
    except Exception as exc:  # missing littlecms, unusual or broken profile
        notes.append(f"ignored embedded ICC profile ({exc})")
        return img
    if out is None:
        return img
    out.info = {k: v for k, v in img.info.items() if k != "icc_profile"}
    return out


def _scale_high_depth(values: np.ndarray, mode: str) -> np.ndarray:
    """Map a 16/32-bit integer or float gray array to uint8 without clipping.

    Integer data inside ``[0, 65535]`` is 16-bit and divided by 257 (0 -> 0, 65535 -> 255);
    floats inside ``[0, 1]`` are multiplied by 255 and floats inside ``[0, 255]`` kept; anything
    else is stretched from its actual min..max range to 0..255.
    """
    v = np.asarray(values, dtype=np.float64)
    finite = v[np.isfinite(v)]
    lo, hi = (float(finite.min()), float(finite.max())) if finite.size else (0.0, 0.0)
    if mode == "F" and lo >= 0.0 and hi <= 1.0:
        out = v * 255.0
    elif mode == "F" and lo >= 0.0 and hi <= 255.0:
        out = v
    elif mode != "F" and lo >= 0.0 and hi <= 65535.0:
        out = v / 257.0
    else:
        out = (v - lo) * (255.0 / (hi - lo)) if hi > lo else np.zeros_like(v)
    out = np.nan_to_num(out, nan=0.0, posinf=255.0, neginf=0.0)
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)


def _gray_to_rgb(gray: np.ndarray) -> np.ndarray:
    """Stack an (h, w) uint8 array into (h, w, 3)."""
    return np.repeat(gray[:, :, None], 3, axis=2)


def _flatten_rgba(rgba: np.ndarray, notes: list[str]) -> np.ndarray:
    """Composite an (h, w, 4) uint8 array over white; note it when any pixel is not opaque."""
    alpha = rgba[:, :, 3:4].astype(np.uint32)
    if alpha.min() == 255:
        return rgba[:, :, :3]
    notes.append("alpha channel flattened over white")
    rgb = rgba[:, :, :3].astype(np.uint32)
    out = (rgb * alpha + 255 * (255 - alpha) + 127) // 255
    return out.astype(np.uint8)


def _array_to_rgb(arr: np.ndarray, name: str, notes: list[str]) -> np.ndarray:
    """Convert a numpy image ((h, w), (h, w, 1|3|4); uint8/uint16/bool/float) to RGB uint8."""
    if arr.ndim == 3 and arr.shape[2] == 1:
        arr = arr[:, :, 0]
    if not (arr.ndim == 2 or (arr.ndim == 3 and arr.shape[2] in (3, 4))):
        raise InvalidImageError(f"{name}: expected shape (h, w), (h, w, 3) or (h, w, 4), got {arr.shape}")
    if arr.shape[0] == 0 or arr.shape[1] == 0:
        raise InvalidImageError(f"{name}: image has zero size ({arr.shape[1]}x{arr.shape[0]})")
    _check_pixel_count((arr.shape[1], arr.shape[0]), name)
    u8 = _array_to_uint8(arr, name)
    if u8.ndim == 2:
        return _gray_to_rgb(u8)
    if u8.shape[2] == 4:
        return _flatten_rgba(u8, notes)
    return u8


def _array_to_uint8(arr: np.ndarray, name: str) -> np.ndarray:
    """Scale array values to uint8: uint16 / 257, float [0, 1] * 255, bool -> 0/255."""
    if arr.dtype == np.uint8:
        return arr
    if arr.dtype == np.bool_:
        return arr.astype(np.uint8) * 255
    if arr.dtype == np.uint16:
        return np.rint(arr.astype(np.float64) / 257.0).astype(np.uint8)
    if np.issubdtype(arr.dtype, np.floating):
        if not np.all(np.isfinite(arr)):
            raise InvalidImageError(f"{name}: float pixels contain NaN or infinity")
        lo, hi = float(arr.min()), float(arr.max())
        if lo < 0.0 or hi > 1.0:
            raise InvalidImageError(f"{name}: float pixels must lie in [0, 1], got [{lo:g}, {hi:g}]")
        return np.rint(arr.astype(np.float64) * 255.0).astype(np.uint8)
    raise InvalidImageError(f"{name}: unsupported pixel dtype {arr.dtype} (use uint8, uint16 or float)")


# --------------------------------------------------------------------------- final steps


def _finish(rgb: np.ndarray, name: str, max_side: int, notes: list[str],
            original: tuple[int, int] | None = None) -> LoadedImage:
    """Check the minimum size, downscale if needed and build the :class:`LoadedImage`.
    ``original`` is the full (w, h) when ``rgb`` was already reduced while decoding."""
    h, w = rgb.shape[:2]
    if w == 0 or h == 0:
        raise InvalidImageError(f"{name}: image has zero size ({w}x{h})")
    if original is not None:
        w, h = original
    if min(w, h) < MIN_SIDE:
        raise InvalidImageError(f"{name}: image too small ({w}x{h}; need at least {MIN_SIDE} px per side)")
    scale = 1.0
    if max(w, h) > max_side:
        rgb, scale = _downscale(rgb, max_side, (w, h))
        notes.append(f"downscaled from {w}x{h} to {rgb.shape[1]}x{rgb.shape[0]}")
    # always a fresh C-contiguous copy: never alias a caller's array or a PIL buffer
    pixels = np.array(rgb, dtype=np.uint8, order="C", copy=True)
    return LoadedImage(pixels=pixels, source=name, original_size=(int(w), int(h)),
                       scale=float(scale), warnings=tuple(notes))


def _downscale(rgb: np.ndarray, max_side: int, original: tuple[int, int]) -> tuple[np.ndarray, float]:
    """Resize so the longest side is ``max_side`` (LANCZOS with an integer pre-reduce); the
    size and scale follow the ``original`` (w, h), which ``rgb`` may already be reduced from."""
    w, h = original
    scale = max_side / max(w, h)
    if w >= h:
        size = (max_side, max(1, round(h * scale)))
    else:
        size = (max(1, round(w * scale)), max_side)
    img = Image.fromarray(np.ascontiguousarray(rgb))
    out = img.resize(size, Image.Resampling.LANCZOS, reducing_gap=3.0)
    return np.asarray(out), scale
