"""Image files through OpenImageIO: linear float EXR, 8-bit sRGB PNG, written atomically.

Renders are linear RGB(A) float32. EXR (and HDR/TIFF float) keep the linear values; PNG
and JPEG are 8-bit and get the sRGB transfer curve on write and its inverse on read, so a
round trip returns linear values within 8-bit quantisation.
"""
import os

import numpy as np

from .fileio import atomic_path

__all__ = ["write_image", "read_image", "srgb_encode", "srgb_decode"]

_EIGHT_BIT = (".png", ".jpg", ".jpeg")
_FLOAT = (".exr", ".hdr", ".tif", ".tiff")


def _oiio():
    try:
        import OpenImageIO as oiio
    except ImportError as exc:  # pragma: no cover - a declared dependency
        raise ImportError("pyvox needs OpenImageIO for image files (pip install openimageio)") from exc
    return oiio


def srgb_encode(x):
    """Linear [0, 1] -> sRGB-encoded [0, 1] (IEC 61966-2-1), float64."""
    x = np.clip(np.asarray(x, dtype=np.float64), 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1.0 / 2.4) - 0.055)


def srgb_decode(y):
    """sRGB-encoded [0, 1] -> linear [0, 1], float64."""
    y = np.clip(np.asarray(y, dtype=np.float64), 0.0, 1.0)
    return np.where(y <= 0.04045, y / 12.92, np.power((y + 0.055) / 1.055, 2.4))


def _ext(path):
    e = os.path.splitext(str(path))[1].lower()
    if e not in _EIGHT_BIT + _FLOAT:
        raise ValueError("image format of %r is not supported; use one of %s" % (str(path), _EIGHT_BIT + _FLOAT))
    return e


def write_image(path, image):
    """Write a linear image; the format follows the extension.

    EXR/HDR/TIFF store float32 as given; PNG/JPEG store sRGB-encoded 8-bit values (alpha
    stays linear; JPEG drops it). The file appears atomically (temporary file, then rename).

    Parameters
    ----------
    path : str or PathLike, ending in .exr, .hdr, .tif, .tiff, .png, .jpg or .jpeg
    image : (H, W), (H, W, 3) or (H, W, 4) float, finite

    Raises
    ------
    ValueError
        For an unsupported extension, a bad shape, or NaN/Inf values.
    """
    e = _ext(path)
    img = np.asarray(image, dtype=np.float32)
    if img.ndim == 2:
        img = img[:, :, None]
    if img.ndim != 3 or img.shape[2] not in (1, 3, 4) or img.shape[0] < 1 or img.shape[1] < 1:
        raise ValueError("image must be (H, W), (H, W, 3) or (H, W, 4), got shape %s" % (np.shape(image),))
    if not np.all(np.isfinite(img)):
        raise ValueError("image holds NaN or Inf")
    oiio = _oiio()
    h, w, c = img.shape
    if e in _EIGHT_BIT:
        if e != ".png" and c == 4:
            img, c = img[:, :, :3], 3
        out = img.astype(np.float64).copy()
        n = 3 if c >= 3 else 1
        out[:, :, :n] = srgb_encode(out[:, :, :n])
        data = np.round(np.clip(out, 0.0, 1.0) * 255.0).astype(np.uint8)
        fmt = oiio.UINT8
    else:
        data, fmt = np.ascontiguousarray(img), oiio.FLOAT
    with atomic_path(path, suffix=e) as tmp:
        spec = oiio.ImageSpec(w, h, c, fmt)
        o = oiio.ImageOutput.create(tmp)
        if o is None or not o.open(tmp, spec):
            raise OSError("cannot write %s: %s" % (path, oiio.geterror()))
        ok = o.write_image(np.ascontiguousarray(data))
        err = o.geterror()
        o.close()
        if not ok:
            raise OSError("cannot write %s: %s" % (path, err))


def read_image(path):
    """Read an image as (H, W, C) float32 linear values (sRGB decoded for 8-bit PNG/JPEG).

    Raises
    ------
    FileNotFoundError when the file does not exist; ValueError when OpenImageIO cannot read it.
    """
    path = str(path)
    if not os.path.exists(path):
        raise FileNotFoundError(path)
    oiio = _oiio()
    inp = oiio.ImageInput.open(path)
    if inp is None:
        raise ValueError("cannot read image %s: %s" % (path, oiio.geterror()))
    try:
        spec = inp.spec()
        data = inp.read_image(oiio.FLOAT)
        if data is None:
            raise ValueError("cannot read image %s: %s" % (path, inp.geterror()))
    finally:
        inp.close()
    img = np.asarray(data, dtype=np.float32).reshape(spec.height, spec.width, spec.nchannels)
    if os.path.splitext(path)[1].lower() in _EIGHT_BIT:
        n = 3 if spec.nchannels >= 3 else 1
        img = img.copy()
        img[:, :, :n] = srgb_decode(img[:, :, :n]).astype(np.float32)
    return img
