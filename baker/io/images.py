"""Image reading and writing through OpenImageIO. Pixels are float32 (H, W, C), row 0 at the top.

Everything is stored linear (no sRGB transfer); ``metadata`` becomes image attributes (EXR header
fields, PNG text chunks) so a map says what it holds (space, convention, range, roughness...).
"""

from pathlib import Path

import numpy as np

from baker.errors import ImageError
from baker.io.files import atomic_path

# storage format name -> OpenImageIO pixel type
PIXEL_TYPES = {"png8": "uint8", "png16": "uint16", "exr": "half", "exr32": "float", "hdr": "float"}
PNG16_LEVEL = 3
EXTENSIONS = {"png8": ".png", "png16": ".png", "exr": ".exr", "exr32": ".exr", "hdr": ".hdr"}


def _oiio():
    """The OpenImageIO module, imported on first use: off the `baker schema` / `baker --help` path."""
    import OpenImageIO

    return OpenImageIO


def read_image(path) -> np.ndarray:
    """Read an image as float32 ``(H, W, C)``; 8/16-bit integers are scaled to [0, 1].

    Raises ImageError naming the file when it is missing or cannot be decoded.
    """
    oiio = _oiio()
    path = Path(path)
    if not path.is_file():
        raise ImageError(f"{path}: file not found")
    inp = oiio.ImageInput.open(str(path))
    if inp is None:
        raise ImageError(f"{path}: cannot open image ({oiio.geterror()})")
    try:
        pixels = inp.read_image(0, 0, 0, inp.spec().nchannels, "float")
        if pixels is None:
            raise ImageError(f"{path}: cannot decode image ({inp.geterror()})")
    finally:
        inp.close()
    pixels = np.asarray(pixels, dtype=np.float32)
    if pixels.ndim == 2:
        pixels = pixels[:, :, None]
    return pixels


def read_metadata(path) -> dict:
    """Image attributes (EXR header fields / PNG text chunks) as a ``{name: value}`` dict."""
    oiio = _oiio()
    inp = oiio.ImageInput.open(str(path))
    if inp is None:
        raise ImageError(f"{path}: cannot open image ({oiio.geterror()})")
    try:
        spec = inp.spec()
        return {p.name: p.value for p in spec.extra_attribs}
    finally:
        inp.close()


def write_image(path, pixels, *, fmt=None, metadata=None):
    """Write float ``pixels`` (H, W) or (H, W, C) to ``path`` atomically.

    fmt : one of PIXEL_TYPES; default from the extension (.png -> png16, .exr -> exr, .hdr -> hdr).
    Integer formats clip to [0, 1] and round to nearest; values are linear (no sRGB curve).
    metadata : {name: str | int | float} attributes written into the file.
    """
    oiio = _oiio()
    path = Path(path)
    pixels = np.asarray(pixels, dtype=np.float32)
    if pixels.ndim == 2:
        pixels = pixels[:, :, None]
    if fmt is None:
        fmt = {".png": "png16", ".exr": "exr", ".hdr": "hdr"}.get(path.suffix.lower())
    if fmt not in PIXEL_TYPES:
        raise ImageError(f"{path}: unsupported image format {fmt!r} (one of {', '.join(PIXEL_TYPES)})")
    height, width, channels = pixels.shape
    pixel_type = PIXEL_TYPES[fmt]
    if pixel_type in ("uint8", "uint16"):
        scale = 255.0 if pixel_type == "uint8" else 65535.0
        data = np.rint(np.clip(pixels, 0.0, 1.0) * scale).astype(np.uint8 if scale == 255.0 else np.uint16)
    else:
        data = pixels
    spec = oiio.ImageSpec(width, height, channels, pixel_type)
    spec.attribute("oiio:ColorSpace", "Linear" if pixel_type not in ("uint8", "uint16") else "linear")
    spec.attribute("Software", "baker")
    spec.attribute("DateTime", "")  # no timestamp: reruns must give bit-identical files
    if fmt == "png16":
        # zlib level 3, measured on the bunny's 2048^2 normal map: 0.89 s against 1.25 s at the
        # default 6 for a file 4% larger (8-bit maps keep 6: there level 3 grows them by 19%)
        spec.attribute("png:compressionLevel", PNG16_LEVEL)
    for name, value in (metadata or {}).items():
        spec.attribute(name, str(value) if fmt.startswith("png") or not isinstance(value, (int, float)) else value)
    with atomic_path(path) as tmp:
        out = oiio.ImageOutput.create(str(tmp))
        if out is None or not out.open(str(tmp), spec):
            raise ImageError(f"{path}: cannot write image ({oiio.geterror()})")
        ok = out.write_image(np.ascontiguousarray(data))
        out.close()
        if not ok:
            raise ImageError(f"{path}: cannot write image ({out.geterror()})")
