"""Image error metrics for LoD evaluation: FLIP (``flip-evaluator``) and masked L1.

Renders are linear RGB(A) float. :func:`flip` tone-maps them the way a PNG of the render
would show them (exposure, clip to [0, 1], sRGB transfer curve) and runs NVIDIA's FLIP
(Andersson et al. 2020, the ``flip-evaluator`` package) in its LDR mode; ``hdr=True`` runs
HDR-FLIP on the linear values instead. The per-pixel FLIP map is computed over the whole
image (its filters need the neighbourhood) and then averaged over the mask, which is how
the paper's §5.3 ignores the background. :func:`mask_from_alpha` derives that mask from the
ground truth's alpha channel (the fraction of camera rays that met the medium).
"""
import numpy as np

__all__ = ["flip", "flip_map", "l1", "mask_from_alpha", "to_ldr"]

#: A pixel belongs to the object when this fraction of its camera rays met the medium.
ALPHA_THRESHOLD = 1e-3


def _image(x, name):
    a = np.asarray(x, dtype=np.float64)
    if a.ndim == 2:
        a = np.repeat(a[:, :, None], 3, axis=2)
    if a.ndim != 3 or a.shape[2] not in (1, 3, 4) or a.shape[0] < 1 or a.shape[1] < 1:
        raise ValueError("%s must be an (H, W), (H, W, 1), (H, W, 3) or (H, W, 4) image, got shape %s"
                         % (name, np.shape(x)))
    if not np.all(np.isfinite(a)):
        raise ValueError("%s holds NaN or Inf" % name)
    if a.shape[2] == 1:
        a = np.repeat(a, 3, axis=2)
    return a[:, :, :3]


def _pair(ref, test):
    r, t = _image(ref, "ref"), _image(test, "test")
    if r.shape != t.shape:
        raise ValueError("ref and test differ in size: %s vs %s" % (r.shape[:2], t.shape[:2]))
    return r, t


def _mask(mask, shape):
    if mask is None:
        return None
    m = np.asarray(mask)
    if m.shape != tuple(shape):
        raise ValueError("mask must have the image's shape %s, got %s" % (tuple(shape), m.shape))
    m = m.astype(bool)
    if not m.any():
        raise ValueError("mask selects no pixel")
    return m


def mask_from_alpha(image, threshold=ALPHA_THRESHOLD):
    """Foreground mask of a render: pixels whose alpha exceeds ``threshold``.

    Parameters
    ----------
    image : (H, W, 4) float, a render (linear RGB + alpha)
    threshold : float in [0, 1)

    Returns
    -------
    (H, W) bool
    """
    a = np.asarray(image)
    if a.ndim != 3 or a.shape[2] != 4:
        raise ValueError("mask_from_alpha needs an (H, W, 4) RGBA render, got shape %s" % (a.shape,))
    if not 0.0 <= float(threshold) < 1.0:
        raise ValueError("threshold must lie in [0, 1), got %r" % threshold)
    return a[:, :, 3] > threshold


def to_ldr(image, exposure=1.0):
    """Linear RGB(A) -> sRGB-encoded RGB in [0, 1] (exposure, clip, sRGB curve), float32 (H, W, 3)."""
    from .image import srgb_encode
    e = float(exposure)
    if not (np.isfinite(e) and e > 0):
        raise ValueError("exposure must be finite and > 0, got %r" % exposure)
    return srgb_encode(_image(image, "image") * e).astype(np.float32)


#: the darkest reference HDR-FLIP is run on (largest luminance, after the exposure); see flip_map
HDR_MIN_LUMINANCE = 1e-6


def _flip_module():
    try:
        import flip_evaluator
    except ImportError as exc:  # optional: only the evaluation needs it
        raise ImportError("FLIP needs the flip-evaluator package (pip install flip-evaluator)") from exc
    return flip_evaluator


def flip_map(ref, test, exposure=1.0, hdr=False, ppd=None):
    """Per-pixel FLIP error of ``test`` against ``ref``.

    Parameters
    ----------
    ref, test : (H, W, 3) or (H, W, 4) float, linear renders of one size (alpha ignored)
    exposure : float > 0, multiplies the linear values before the LDR tone map
    hdr : bool, HDR-FLIP on the linear values (FLIP's own exposure range) instead of LDR
    ppd : float or None, pixels per degree of visual angle (default FLIP's 67)

    Returns
    -------
    (H, W) float32 in [0, 1]
    """
    r, t = _pair(ref, test)
    params = {}
    if ppd is not None:  # flip-evaluator would sys.exit on ppd <= 0 and return NaN for NaN
        p = float(ppd)
        if not (np.isfinite(p) and p > 0):
            raise ValueError("ppd must be finite and > 0 (pixels per degree), got %r" % (ppd,))
        params["ppd"] = p
    if hdr:
        e = float(exposure)
        if not (np.isfinite(e) and e > 0):
            raise ValueError("exposure must be finite and > 0, got %r" % (exposure,))
        big = float(np.finfo(np.float32).max)
        for a, name in ((r, "ref"), (t, "test")):
            if np.abs(a).max() * e > big:
                raise ValueError("%s times exposure overflows float32 (HDR-FLIP's precision)" % name)
        r32, t32 = (r * e).astype(np.float32), (t * e).astype(np.float32)
        # FLIP's exposure range starts at log2(x / max Y) and stops at log2(x / max(median Y,
        # eps)): a reference darker than eps reverses it, and flip-evaluator then ends the
        # process (C exit, nothing to catch; measured below 1.5e-7 with 1.4.x-1.7)
        ymax = float((r32 @ np.float32([0.2126, 0.7152, 0.0722])).max())
        if ymax < HDR_MIN_LUMINANCE:
            raise ValueError("HDR-FLIP needs a reference with light in it: its largest luminance is %.3g "
                             "(times exposure), under %g, where FLIP's exposure range is empty; raise "
                             "exposure or use hdr=False" % (ymax, HDR_MIN_LUMINANCE))
        m, _, _ = _flip_module().evaluate(r32, t32, "HDR", inputsRGB=False, applyMagma=False,
                                          computeMeanError=False, parameters=params)
    else:
        m, _, _ = _flip_module().evaluate(to_ldr(r, exposure), to_ldr(t, exposure), "LDR", inputsRGB=True,
                                      applyMagma=False, computeMeanError=False, parameters=params)
    return np.asarray(m, dtype=np.float32).reshape(r.shape[:2])


def flip(ref, test, mask=None, exposure=1.0, hdr=False, ppd=None):
    """Mean FLIP error of ``test`` against ``ref`` (0: identical), over ``mask`` if given.

    Parameters
    ----------
    ref, test : (H, W, 3) or (H, W, 4) float, linear renders (alpha ignored)
    mask : (H, W) bool or None; the map is computed on the whole image, averaged over the mask
    exposure, hdr, ppd : see :func:`flip_map`

    Returns
    -------
    float
    """
    m = flip_map(ref, test, exposure, hdr, ppd)
    k = _mask(mask, m.shape)
    return float(m.mean(dtype=np.float64) if k is None else m[k].mean(dtype=np.float64))


def l1(ref, test, mask=None):
    """Mean absolute error over pixels and RGB channels (linear values), over ``mask`` if given.

    Parameters
    ----------
    ref, test : (H, W, 3) or (H, W, 4) float, linear renders (alpha ignored)
    mask : (H, W) bool or None

    Returns
    -------
    float
    """
    r, t = _pair(ref, test)
    d = np.abs(r - t).mean(axis=2)
    k = _mask(mask, d.shape)
    return float(d.mean() if k is None else d[k].mean())
