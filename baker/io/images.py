"""Image reading and writing. Pixels are float32 (H, W, C), row 0 at the top.

Colour spaces: every file says how its values are encoded. ``colour="linear"`` (maps: normals,
heights, AO, ...) and ``"srgb"`` (display images: values already sRGB-encoded); both Rec. 709 /
sRGB primaries with a D65 white. A PNG carries cICP (ITU-T H.273 codes: primaries 1, transfer 8
linear or 13 sRGB, matrix 0, full range), gAMA (1.0 or 1/2.2), cHRM (the primaries) and, for sRGB,
the sRGB chunk (perceptual intent); the set libpng/OpenImageIO write for sRGB. An EXR carries the
standard ``chromaticities`` attribute (EXR is linear by definition). ``metadata`` becomes image
attributes (EXR header fields, PNG text chunks) so a map says what it holds (space, convention,
range, roughness...).

Deliverables: ``dither_to_8bit`` turns a map into 8-bit values with a 16 x 16 Bayer ordered dither
(deterministic; exact where the values are already 8-bit), for the 8-bit PNGs a GLB embeds next to
the 16-bit / EXR masters (viewers truncate 16-bit PNGs to 8 bits, which bands).
Reading, and writing EXR and HDR, go through OpenImageIO. PNG is written here (``_png``): the
values quantised and the rows Paeth-filtered in compiled loops, deflated by ISA-L (``isal``, the
zlib format, 4-30x zlib's speed) in pieces on the thread pool, joined into one zlib stream (each
piece but the last ends in a full flush, so the pieces concatenate, as pigz does); the pieces are
a fixed number of rows, so the bytes do not depend on the thread count. Any PNG decoder reads it
(tests/test_images.py: a decoder written from the specification, Pillow and OpenImageIO).
"""

import functools
import struct
import zlib
from pathlib import Path

import numpy as np

from baker.errors import ImageError
from baker.io.files import atomic_path

# storage format name -> OpenImageIO pixel type
PIXEL_TYPES = {"png8": "uint8", "png16": "uint16", "exr": "half", "exr32": "float", "hdr": "float"}
EXTENSIONS = {"png8": ".png", "png16": ".png", "exr": ".exr", "exr32": ".exr", "hdr": ".hdr"}
# ISA-L's deflate level (0-3) for every PNG, measured on the bunny's 2048^2 maps (docs/speed.md):
# 16-bit normal map 0.077 s for 8.79 MB (zlib level 1: 0.345 s, 9.33 MB); 8-bit maps the size of
# zlib's level 3 (+2%) at 8-12x its speed, 11-15% larger than zlib's level 6 at 25-35x; levels 2
# and 3 are no smaller on these maps
PNG_LEVEL = 1
PNG_PIECE_BYTES = 1 << 22  # filtered bytes per deflate piece (rounded to whole rows)
COLOUR_SPACES = ("linear", "srgb")
# Rec. 709 / sRGB primaries and D65 white point: red x, y, green x, y, blue x, y, white x, y
REC709_CHROMATICITIES = (0.64, 0.33, 0.30, 0.60, 0.15, 0.06, 0.3127, 0.3290)
# cICP (ITU-T H.273): colour primaries, transfer characteristics, matrix coefficients, full range flag
CICP = {"linear": (1, 8, 0, 1), "srgb": (1, 13, 0, 1)}
PNG_GAMMA = {"linear": 100000, "srgb": 45455}  # gAMA: the encoding gamma x 100000 (1.0, 1/2.2)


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


def write_image(path, pixels, *, fmt=None, metadata=None, colour="linear"):
    """Write float ``pixels`` (H, W) or (H, W, C) to ``path`` atomically.

    fmt : one of PIXEL_TYPES; default from the extension (.png -> png16, .exr -> exr, .hdr -> hdr).
    Integer formats clip to [0, 1] and round to nearest; the values are written as given (no curve
    applied here). colour : how they are encoded, one of COLOUR_SPACES, tagged in the file ("srgb"
    only for PNG). metadata : {name: str | int | float} attributes written into the file.
    """
    path = Path(path)
    pixels = np.asarray(pixels, dtype=np.float32)
    if pixels.ndim == 2:
        pixels = pixels[:, :, None]
    if fmt is None:
        fmt = {".png": "png16", ".exr": "exr", ".hdr": "hdr"}.get(path.suffix.lower())
    if fmt not in PIXEL_TYPES:
        raise ImageError(f"{path}: unsupported image format {fmt!r} (one of {', '.join(PIXEL_TYPES)})")
    if colour not in COLOUR_SPACES or (colour != "linear" and not fmt.startswith("png")):
        raise ImageError(f"{path}: colour space {colour!r} cannot be written as {fmt} "
                         f"(PNG: {', '.join(COLOUR_SPACES)}; EXR and HDR: linear)")
    height, width, channels = pixels.shape
    pixel_type = PIXEL_TYPES[fmt]
    if fmt.startswith("png"):
        if channels not in _PNG_COLOUR:
            raise ImageError(f"{path}: a PNG holds 1 to 4 channels, not {channels}")
        data = quantise(pixels, np.uint8 if pixel_type == "uint8" else np.uint16)
        encoded = png_bytes(data, metadata=metadata, colour=colour)
        with atomic_path(path) as tmp:
            Path(tmp).write_bytes(encoded)
        return
    oiio = _oiio()
    spec = oiio.ImageSpec(width, height, channels, pixel_type)
    spec.attribute("oiio:ColorSpace", "Linear")
    if fmt.startswith("exr"):  # OpenEXR's standard attribute: the primaries of the linear values
        spec.attribute("chromaticities", oiio.TypeDesc("float[8]"), REC709_CHROMATICITIES)
    spec.attribute("Software", "baker")
    spec.attribute("DateTime", "")  # no timestamp: reruns must give bit-identical files
    for name, value in (metadata or {}).items():
        spec.attribute(name, value if isinstance(value, (int, float)) else str(value))
    with atomic_path(path) as tmp:
        out = oiio.ImageOutput.create(str(tmp))
        if out is None or not out.open(str(tmp), spec):
            raise ImageError(f"{path}: cannot write image ({oiio.geterror()})")
        ok = out.write_image(np.ascontiguousarray(pixels))
        out.close()
        if not ok:
            raise ImageError(f"{path}: cannot write image ({out.geterror()})")


_PNG_COLOUR = {1: 0, 2: 4, 3: 2, 4: 6}  # channels -> PNG colour type (grey, grey + alpha, RGB, RGBA)


def png_bytes(data, *, metadata=None, colour="linear"):
    """The PNG file bytes of ``data`` (H, W, C) uint8 or uint16 (C 1..4), tagged ``colour``, with
    ``metadata`` (and Software: baker) as text chunks; what ``write_image`` writes. colour None: no
    colour chunks, for a PNG inside a glTF file (whose texture slot says how it is encoded: glTF
    viewers must ignore PNG colour chunks, and the Khronos validator warns of them)."""
    return _png(data, {"Software": "baker", **(metadata or {})}, colour)


def quantise(pixels, dtype):
    """round(clip(pixels, 0, 1) * max) as ``dtype`` (np.uint8 or np.uint16), in float32 arithmetic
    as numpy's ``np.rint(np.clip(p, 0, 1) * 65535.0).astype(np.uint16)`` computes it (ties to
    even), in one compiled pass; NaN gives 0. pixels (H, W, C) float32."""
    pixels = np.ascontiguousarray(pixels, np.float32)
    out = np.empty(pixels.shape, dtype)
    _quantise()(pixels.reshape(-1), np.float32(np.iinfo(dtype).max), out.reshape(-1))
    return out


def dither_to_8bit(pixels):
    """8-bit values of ``pixels`` (H, W) or (H, W, C) float in [0, 1] (clipped): the 16-bit master's
    values (rounded to 1/65535 first, so the result depends only on the stored master) scaled to
    [0, 255] and rounded down after adding the 16 x 16 Bayer threshold (m + 0.5) / 256 of the texel
    (row % 16, column % 16), the same for every channel. Deterministic; a value already on the
    8-bit grid is kept exactly; over any 16 x 16 tile of a constant the mean is within 1/512 of a
    step of the value, and every texel within one step (tests/test_images.py measures both).

    Returns (H, W, C) uint8.
    """
    pixels = np.asarray(pixels, np.float32)
    pixels = pixels[:, :, None] if pixels.ndim == 2 else pixels
    master = quantise(pixels, np.uint16)  # the 16-bit values v
    out = np.empty(master.shape, np.uint8)
    _dither()(master, _bayer(), out)
    return out


@functools.cache
def _bayer():
    """(16, 16) int64 Bayer index matrix m, 0..255 (M_2n = [[4 M_n, 4 M_n + 2], [4 M_n + 3, 4 M_n + 1]]);
    the thresholds are (m + 0.5) / 256."""
    index = np.zeros((1, 1), np.int64)
    while index.shape[0] < 16:
        index = np.block([[4 * index, 4 * index + 2], [4 * index + 3, 4 * index + 1]])
    return index


def _png(data, text, colour):
    """PNG file bytes of ``data`` (H, W, C) uint8 or uint16: IHDR, the colour chunks of ``colour``
    (cICP, sRGB for sRGB, gAMA, cHRM; none for None), a tEXt chunk per ``text`` item, the IDAT pieces, IEND."""
    from isal import isal_zlib

    from baker.parallel import map_chunks

    height, width, channels = data.shape
    depth = 8 * data.dtype.itemsize
    raw = np.ascontiguousarray(data.astype(">u2") if depth == 16 else data).view(np.uint8).reshape(height, -1)
    filtered = np.empty((height, raw.shape[1] + 1), np.uint8)
    rows = max(1, PNG_PIECE_BYTES // filtered.shape[1])
    starts = list(range(0, height, rows))

    def piece(index):
        start = starts[index]
        stop = min(start + rows, height)
        _paeth()(raw, channels * depth // 8, filtered, start, stop)
        deflate = isal_zlib.compressobj(PNG_LEVEL, zlib.DEFLATED, -15, 9)
        last = index == len(starts) - 1
        return deflate.compress(filtered[start:stop]) + deflate.flush(zlib.Z_FINISH if last else zlib.Z_FULL_FLUSH)

    pieces = list(map_chunks(piece, range(len(starts))))
    pieces[0] = b"\x78\x01" + pieces[0]  # zlib header: deflate, 32K window
    pieces[-1] += struct.pack(">I", isal_zlib.adler32(filtered))

    def chunk(tag, body):
        return struct.pack(">I", len(body)) + tag + body + struct.pack(">I", isal_zlib.crc32(body, isal_zlib.crc32(tag)))

    header = struct.pack(">IIBBBBB", width, height, depth, _PNG_COLOUR[channels], 0, 0, 0)
    colour_chunks = []
    if colour is not None:
        colour_chunks.append(chunk(b"cICP", bytes(CICP[colour])))
        if colour == "srgb":
            colour_chunks.append(chunk(b"sRGB", b"\0"))  # rendering intent 0: perceptual
        colour_chunks += [chunk(b"gAMA", struct.pack(">I", PNG_GAMMA[colour])),
                          chunk(b"cHRM", struct.pack(">8I", *(round(c * 100000) for c in REC709_CHROMATICITIES)))]
    text_chunks = [chunk(b"tEXt", f"{name}\0{value}".encode("latin-1", "replace")) for name, value in text.items()]
    return b"".join([b"\x89PNG\r\n\x1a\n", chunk(b"IHDR", header), *colour_chunks,
                     *text_chunks, *(chunk(b"IDAT", p) for p in pieces), chunk(b"IEND", b"")])


@functools.cache
def _dither():
    """The compiled ordered dither (numba imported on first use: off the `baker schema` path)."""
    import numba

    @numba.njit(cache=True, nogil=True)
    def dither(master, index, out):
        """out[y, x, c] = floor(v / 65535 * 255 + (2 m + 1) / 512), v = master[y, x, c] (H, W, C) uint16,
        m = index[y % 16, x % 16], in exact integer arithmetic: with v * 255 = 65535 k + r, it is k,
        plus 1 where 512 r + 65535 (2 m + 1) >= 65535 * 512."""
        for y in range(master.shape[0]):
            for x in range(master.shape[1]):
                bias = np.int64(65535) * (2 * index[y % 16, x % 16] + 1)
                for c in range(master.shape[2]):
                    scaled = np.int64(master[y, x, c]) * 255
                    k = scaled // 65535
                    out[y, x, c] = k + (1 if 512 * (scaled - 65535 * k) + bias >= 65535 * 512 else 0)

    return dither


@functools.cache
def _quantise():
    """The compiled quantiser (numba imported on first use: off the `baker schema` path)."""
    import numba

    @numba.njit(cache=True, nogil=True)
    def quantise(pixels, top, out):
        """out[i] = rint(min(max(pixels[i], 0), 1) * top) in float32; NaN -> 0."""
        for i in range(pixels.size):
            v = pixels[i]
            v = np.float32(0.0) if not v > 0 else (np.float32(1.0) if v > 1 else v)
            out[i] = np.rint(v * top)

    return quantise


@functools.cache
def _paeth():
    """The compiled Paeth filter (numba imported on first use: off the `baker schema` path)."""
    import numba

    @numba.njit(cache=True, nogil=True)
    def paeth(raw, bpp, out, start, stop):
        """Rows start..stop of ``raw`` (H, S) uint8, Paeth-filtered into ``out`` (H, S + 1) (filter byte 4)."""
        width = raw.shape[1]
        for y in range(start, stop):
            out[y, 0] = 4
            for x in range(width):
                a = np.int32(raw[y, x - bpp]) if x >= bpp else 0
                b = np.int32(raw[y - 1, x]) if y > 0 else 0
                c = np.int32(raw[y - 1, x - bpp]) if x >= bpp and y > 0 else 0
                p = a + b - c
                pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
                predicted = a if pa <= pb and pa <= pc else (b if pb <= pc else c)
                out[y, x + 1] = (np.int32(raw[y, x]) - predicted) & 255

    return paeth
