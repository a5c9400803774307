"""Scene matching: reference-map crop <-> real-time image, then camera position by PnP.

Optional part of navtrade (``pip install navtrade[vision]``: torch, OpenCV); the core never
imports it.

Conventions (on top of those in :mod:`navtrade`):

Images
    2-D ``float32`` arrays in ``[0, 1]``, shape ``(size, size)`` (one band), row ``y`` down,
    column ``x`` right; pixel centres at integer coordinates (OpenCV's convention).
Affines
    ``A_rm`` or just ``A``: ``ndarray, shape (2, 3)``, maps a real-time image pixel ``(x, y)``
    to the reference crop pixel ``A @ [x, y, 1]`` (same pixel convention). Every matcher's
    ``estimate_affine(ref, img)`` returns one, or ``None`` when it has no estimate.
    The network works in normalized coordinates ``theta`` (``torch.nn.functional.affine_grid``,
    ``align_corners=False``); :mod:`navtrade.scenematch.geometry` converts.
Map
    A crop's pixel ``(x, y)`` sits at easting ``E0 + (x + 0.5) * gsd_m`` and northing
    ``N0 - (y + 0.5) * gsd_m``; ``(E0, N0)`` is the outer corner of pixel (0, 0).
Units
    metres, pixels (px), seconds; timings in the JSON reports in milliseconds (``*_ms``).
"""
