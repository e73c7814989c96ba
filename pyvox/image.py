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

    EXR/TIFF store float32 as given; HDR (Radiance RGBE) stores RGB float (alpha dropped, a
    grey image as three equal channels); PNG/JPEG store sRGB-encoded 8-bit values (alpha
    stays linear and is not applied to the colours; JPEG drops it). The file appears
    atomically (temporary file, then rename) and only once it reads back whole. PNG and
    JPEG are encoded in memory and written by Python, so a full disk or a quota raises
    OSError: OpenImageIO's PNG writer reports a failed write as success, with an empty
    file, and libjpeg's error handler ends the process.

    Parameters
    ----------
    path : str or PathLike, ending in .exr, .hdr, .tif, .tiff, .png, .jpg or .jpeg
    image : (H, W), (H, W, 3) or (H, W, 4) float, finite

    Raises
    ------
    ValueError
        For an unsupported extension, a bad shape, or NaN/Inf values.
    OSError
        When the file cannot be written whole (no permission, a full disk, a quota); the
        file at ``path``, if any, is left as it was.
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
    if e in (".jpg", ".jpeg", ".hdr") and img.shape[2] == 4:
        img = img[:, :, :3]
    if e == ".hdr" and img.shape[2] == 1:
        img = np.repeat(img, 3, axis=2)
    h, w, c = img.shape
    if e in _EIGHT_BIT:
        out = img.astype(np.float64).copy()
        n = 3 if c >= 3 else 1
        out[:, :, :n] = srgb_encode(out[:, :, :n])
        data = np.round(np.clip(out, 0.0, 1.0) * 255.0).astype(np.uint8)
        fmt = oiio.UINT8
    else:
        data, fmt = np.ascontiguousarray(img), oiio.FLOAT
    if e in _EIGHT_BIT and os.path.isdir("/dev/fd"):
        # the encoder's bytes, whole, written by Python: its write raises on a full disk or
        # a quota, so no read-back is needed (the writers below are read back)
        blob = _encode_through_pipe(oiio, path, e, data, fmt)
        with atomic_path(path, suffix=e) as tmp:
            with open(tmp, "wb") as f:
                f.write(blob)
                f.flush()
                os.fsync(f.fileno())
        return
    with atomic_path(path, suffix=e) as tmp:
        o = oiio.ImageOutput.create(tmp)
        if o is None or not o.open(tmp, _spec(oiio, w, h, c, fmt)):
            raise OSError("cannot write %s: %s" % (path, (o.geterror() if o is not None else "") or oiio.geterror()))
        ok = o.write_image(data)
        err = o.geterror()
        ok = o.close() and ok
        err = err or o.geterror()
        if not ok:
            raise OSError("cannot write %s: %s" % (path, err or "the writer failed"))
        _check_written(oiio, tmp, path, w, h, c)


def _spec(oiio, w, h, c, fmt):
    spec = oiio.ImageSpec(w, h, c, fmt)
    spec.attribute("oiio:UnassociatedAlpha", 1)  # the channels as given (see _as_given)
    return spec


def _as_given(oiio):
    """Open configuration that reads the channels as stored. PNG's alpha is unassociated,
    and OpenImageIO by default divides the colours by alpha on write (clipping at 1) and
    multiplies them on read, so an RGBA render's partly covered pixels came back dimmed
    or clipped, and its alpha-0 pixels black; pyvox writes and reads every format's
    channels as given, as EXR's are."""
    cfg = oiio.ImageSpec()
    cfg.attribute("oiio:UnassociatedAlpha", 1)
    return cfg


def _encode_through_pipe(oiio, path, e, data, fmt):
    """The bytes of ``data`` (H, W, C) uint8 encoded as PNG or JPEG (extension ``e``):
    OpenImageIO writes them into a pipe (neither format seeks) that a thread drains."""
    import threading
    r, wfd = os.pipe()
    chunks = []

    def drain():
        while True:
            b = os.read(r, 1 << 16)
            if not b:
                return
            chunks.append(b)
    reader = threading.Thread(target=drain, daemon=True)
    reader.start()
    ok, err = False, ""
    try:
        o = oiio.ImageOutput.create("png" if e == ".png" else "jpeg")
        h, w, c = data.shape
        if o is not None and o.open("/dev/fd/%d" % wfd, _spec(oiio, w, h, c, fmt)):
            ok = o.write_image(data)
            err = o.geterror()
            ok = o.close() and ok
        err = err or (o.geterror() if o is not None else "") or oiio.geterror()
    finally:
        os.close(wfd)
        reader.join()
        os.close(r)
    if not ok:
        raise OSError("cannot write %s: %s" % (path, err or "the encoder failed"))
    return b"".join(chunks)


def _read_whole(oiio, path):
    """(spec, float pixels or None, error text) of the file at ``path``, its channels as
    stored (:func:`_as_given`); spec None when it does not open."""
    inp = oiio.ImageInput.open(path, _as_given(oiio))
    if inp is None:
        return None, None, oiio.geterror()
    try:
        return inp.spec(), inp.read_image(oiio.FLOAT), inp.geterror()
    finally:
        inp.close()


def _check_written(oiio, tmp, path, w, h, c):
    """Read the written file back whole (OpenImageIO's PNG writer reports a full disk as
    success and leaves an empty file); an OSError naming ``path`` if it does not match."""
    spec, pixels, err = _read_whole(oiio, tmp)
    if spec is None:
        raise OSError("cannot write %s: the written file does not read back (%s)" % (path, err))
    if pixels is None or (spec.width, spec.height, spec.nchannels) != (w, h, c) or err:
        raise OSError("cannot write %s: the written file does not read back whole (%s)"
                      % (path, err or "%dx%dx%d of %dx%dx%d" % (spec.width, spec.height, spec.nchannels, w, h, c)))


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
    spec, data, err = _read_whole(oiio, path)
    if spec is None or data is None:
        raise ValueError("cannot read image %s: %s" % (path, err))
    img = np.asarray(data, dtype=np.float32).reshape(spec.height, spec.width, spec.nchannels)
    if os.path.splitext(path)[1].lower() in _EIGHT_BIT:
        n = 3 if spec.nchannels >= 3 else 1
        img = img.copy()
        img[:, :, :n] = srgb_decode(img[:, :, :n]).astype(np.float32)
    return img
