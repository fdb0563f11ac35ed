"""The PNG writer (baker.io.images._png) against independent decoders, and the hashing row
grouping the mesh preparation uses (baker.mesh.unique_rows) against np.unique."""

import struct
import zlib

import numpy as np
import pytest
from PIL import Image

from baker.io import images
from baker.io.images import read_image, read_metadata, write_image
from baker.mesh import unique_rows, weld, weld_index, Mesh


def _chunks(data):
    """[(tag, body)] of a PNG file, checking each chunk's CRC."""
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    out, i = [], 8
    while i < len(data):
        (n,) = struct.unpack(">I", data[i:i + 4])
        tag, body = data[i + 4:i + 8], data[i + 8:i + 8 + n]
        assert struct.unpack(">I", data[i + 8 + n:i + 12 + n])[0] == zlib.crc32(tag + body)
        out.append((tag, body))
        i += 12 + n
    return out


def _decode(data):
    """Pixels of a PNG (H, W, C) uint8/uint16 by the specification, independently of the writer:
    zlib over the concatenated IDAT bodies, then each row unfiltered by its filter byte."""
    chunks = _chunks(data)
    width, height, depth, colour = struct.unpack(">IIBB", chunks[0][1][:10])
    channels = {0: 1, 4: 2, 2: 3, 6: 4}[colour]
    bpp = channels * depth // 8
    stream = zlib.decompress(b"".join(body for tag, body in chunks if tag == b"IDAT"))  # checks the adler32
    rows = np.frombuffer(stream, np.uint8).reshape(height, 1 + width * bpp)
    out = np.zeros((height, width * bpp), np.int64)
    for y in range(height):
        kind, line = rows[y, 0], rows[y, 1:].astype(np.int64)
        up = out[y - 1] if y else np.zeros(width * bpp, np.int64)
        for x in range(width * bpp):
            a = out[y, x - bpp] if x >= bpp else 0
            b, c = up[x], (up[x - bpp] if x >= bpp else 0)
            p = a + b - c
            predicted = {0: 0, 1: a, 2: b, 3: (a + b) // 2,
                         4: a if abs(p - a) <= abs(p - b) and abs(p - a) <= abs(p - c) else b if abs(p - b) <= abs(p - c) else c}[kind]
            out[y, x] = (line[x] + predicted) & 255
    raw = out.astype(np.uint8)
    pixels = raw.view(">u2") if depth == 16 else raw
    return pixels.reshape(height, width, channels).astype(np.uint16 if depth == 16 else np.uint8)


@pytest.mark.parametrize("channels", [1, 2, 3, 4])
@pytest.mark.parametrize("fmt", ["png8", "png16"])
def test_png_decodes_to_the_written_values(tmp_path, channels, fmt, monkeypatch):
    monkeypatch.setattr(images, "PNG_PIECE_BYTES", 300)  # several deflate pieces, joined by full flushes
    rng = np.random.default_rng(channels)
    pixels = rng.random((23, 17, channels)).astype(np.float32)
    pixels[0, 0] = 1.5  # clipped
    path = tmp_path / "x.png"
    write_image(path, pixels, fmt=fmt, metadata={"baker:map": "test", "baker:range": 0.25})
    scale = 255 if fmt == "png8" else 65535
    expected = np.rint(np.clip(pixels, 0, 1) * scale)
    data = path.read_bytes()
    assert sum(tag == b"IDAT" for tag, _ in _chunks(data)) > 1
    assert np.array_equal(_decode(data), expected)
    if channels in (1, 3):  # OpenImageIO premultiplies alpha when it reads; without alpha it agrees
        assert np.array_equal(np.rint(read_image(path) * scale), expected)
    if fmt == "png8" or channels == 1:  # Pillow's PNG decoder (it reads 16-bit grey, not 16-bit colour)
        with Image.open(path) as image:
            decoded = np.asarray(image).reshape(expected.shape)
        assert np.array_equal(decoded, expected)
    meta = read_metadata(path)
    assert meta["baker:map"] == "test" and meta["baker:range"] == "0.25" and meta["Software"] == "baker"


def test_png_bytes_are_the_same_on_a_rerun(tmp_path):
    pixels = np.random.default_rng(0).random((64, 64, 3)).astype(np.float32)
    write_image(tmp_path / "a.png", pixels)
    write_image(tmp_path / "b.png", pixels)
    assert (tmp_path / "a.png").read_bytes() == (tmp_path / "b.png").read_bytes()


def test_unique_rows_groups_as_np_unique_does():
    rng = np.random.default_rng(3)
    keys = rng.integers(0, 6, size=(5000, 3))  # many repeats
    ids, first = unique_rows(keys)
    _, inverse = np.unique(keys, axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    # the same partition: rows share an id exactly when np.unique says they are equal
    assert ids.max() + 1 == inverse.max() + 1 == len(first)
    assert np.array_equal(inverse[first][ids], inverse)
    # ids are numbered in the order rows first occur, and first is where
    assert np.array_equal(ids[first], np.arange(len(first)))
    assert np.all(np.diff(first) > 0)
    assert np.array_equal(keys[first][ids], keys)


def test_weld_merges_equal_positions_only():
    positions = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [-0.0, 0, 0], [1, 0, 1e-300], [0, 1, 0]])
    assert weld_index(positions).tolist() == [0, 1, 2, 0, 3, 2]  # -0.0 is 0.0; 1e-300 is not 0
    mesh = Mesh(positions, np.array([[0, 1, 2], [3, 4, 5]]))
    welded = weld(mesh)
    assert welded.faces.tolist() == [[0, 1, 2], [0, 3, 2]]
    assert np.array_equal(welded.positions, positions[[0, 1, 2, 4]])
    already = weld(welded)  # an already welded mesh comes back as it is
    assert np.array_equal(already.positions, welded.positions) and np.array_equal(already.faces, welded.faces)


@pytest.mark.parametrize("shape, channels", [((700, 513, 3), 3), ((300, 256, 2), 3), ((1000, 40), 1), ((64, 64, 5), 4)])
def test_a_thumbnail_is_its_own_thumbnail(shape, channels):
    """A job makes a map's thumbnail beside the map's encoding and writes it once the map is written
    (write_thumbnail of thumbnail(pixels)): the same pixels as from the map's pixels directly."""
    from baker.io.html import THUMBNAIL, thumbnail

    pixels = np.random.default_rng(5).uniform(-0.2, 1.2, shape).astype(np.float32)
    small = thumbnail(pixels)
    assert max(small.shape[:2]) <= THUMBNAIL and small.shape[2] == channels
    np.testing.assert_array_equal(thumbnail(small), small)
