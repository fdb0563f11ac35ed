"""A small KTX 2.0 writer (and reader) for RGBA16F cube maps with mips.

Follows the KTX File Format Specification 2.0 (Khronos): identifier, header, index, level index,
data format descriptor (DFD, Khronos Basic Descriptor Block), key/value data, then the mip
images from the smallest level to the largest, each aligned to lcm(texel block size 8, 4) = 8.
A cube map has faceCount 6, layerCount 0, pixelDepth 0, faces in the order +X -X +Y -Y +Z -Z
inside each level; rows as baker stores them (row 0 is t = 0, the first row OpenGL/Vulkan upload).
No supercompression. The reader exists to check the writer field by field against the spec.
"""

import struct

import numpy as np

from baker import __version__
from baker.io.files import write_bytes_atomic

IDENTIFIER = bytes([0xAB, 0x4B, 0x54, 0x58, 0x20, 0x32, 0x30, 0xBB, 0x0D, 0x0A, 0x1A, 0x0A])  # «KTX 20»\r\n\x1A\n
VK_FORMAT_R16G16B16A16_SFLOAT = 97
HEADER = struct.Struct("<12s9I")  # identifier, vkFormat, typeSize, width, height, depth, layers, faces, levels, scheme
INDEX = struct.Struct("<4I2Q")  # dfdByteOffset, dfdByteLength, kvdByteOffset, kvdByteLength, sgdByteOffset, sgdByteLength
LEVEL = struct.Struct("<3Q")  # byteOffset, byteLength, uncompressedByteLength

# Data Format Descriptor constants (Khronos Data Format Specification 1.3)
KHR_DF_MODEL_RGBSDA = 1
KHR_DF_PRIMARIES_BT709 = 1
KHR_DF_TRANSFER_LINEAR = 1
KHR_DF_SAMPLE_DATATYPE_FLOAT = 0x80
KHR_DF_SAMPLE_DATATYPE_SIGNED = 0x40
CHANNEL_IDS = (0, 1, 2, 15)  # R, G, B, A (KHR_DF_CHANNEL_RGBSDA_ALPHA = 15)
FLOAT_LOWER, FLOAT_UPPER = 0xBF800000, 0x3F800000  # -1.0f and 1.0f, as the spec gives for float samples


def _align(offset, alignment):
    return (offset + alignment - 1) // alignment * alignment


def _dfd_rgba16f():
    """The DFD for VK_FORMAT_R16G16B16A16_SFLOAT: total size word + one basic block with 4 samples."""
    block_size = 24 + 16 * 4
    words = [
        0,  # vendorId 0 (Khronos) | descriptorType 0 (basic) << 17
        2 | (block_size << 16),  # versionNumber 2 (KDFS 1.3) | descriptorBlockSize
    ]
    body = struct.pack("<2I", *words)
    body += bytes([KHR_DF_MODEL_RGBSDA, KHR_DF_PRIMARIES_BT709, KHR_DF_TRANSFER_LINEAR, 0])  # model, primaries, transfer, flags
    body += bytes([0, 0, 0, 0])  # texelBlockDimension0..3 (value - 1): 1 x 1 x 1 x 1
    body += bytes([8, 0, 0, 0, 0, 0, 0, 0])  # bytesPlane0..7
    for index, channel in enumerate(CHANNEL_IDS):
        channel_type = channel | KHR_DF_SAMPLE_DATATYPE_FLOAT | KHR_DF_SAMPLE_DATATYPE_SIGNED
        body += struct.pack("<HBB", 16 * index, 16 - 1, channel_type)  # bitOffset, bitLength - 1, channelType
        body += bytes([0, 0, 0, 0])  # samplePosition0..3
        body += struct.pack("<2I", FLOAT_LOWER, FLOAT_UPPER)
    return struct.pack("<I", 4 + len(body)) + body


def _key_values(entries):
    """Key/value data: entries sorted by key bytes, each length-prefixed, NUL-terminated, padded to 4."""
    data = b""
    for key in sorted(entries, key=lambda k: k.encode("utf-8")):
        pair = key.encode("utf-8") + b"\0" + str(entries[key]).encode("utf-8") + b"\0"
        data += struct.pack("<I", len(pair)) + pair
        data += b"\0" * (_align(len(data), 4) - len(data))
    return data


def encode_cube_ktx2(mips, *, metadata=None):
    """KTX2 bytes for a cube map with mips.

    mips : list of (6, N_m, N_m, 3 or 4) float arrays, N_m = max(1, N_0 >> m); alpha defaults to 1.
    metadata : extra {key: value} written to the key/value data (keys must not start with 'KTX').
    """
    size = mips[0].shape[1]
    for level, faces in enumerate(mips):
        expected = max(1, size >> level)
        if faces.shape[:3] != (6, expected, expected):
            raise ValueError(f"KTX2 cube mip {level} must be (6, {expected}, {expected}, C), got {faces.shape}")
    # 1. pixel data per level: RGBA half floats, faces in order
    images = []
    for faces in mips:
        rgba = np.ones(faces.shape[:3] + (4,), dtype=np.float16)
        rgba[..., : min(4, faces.shape[3])] = np.asarray(faces[..., :4], dtype=np.float32).astype(np.float16)
        images.append(np.ascontiguousarray(rgba).tobytes())
    # 2. layout: header, index, level index, DFD, KVD, then levels smallest first
    level_count = len(mips)
    dfd = _dfd_rgba16f()
    entries = {"KTXorientation": "rd", "KTXwriter": f"baker {__version__}"}
    entries.update(metadata or {})
    kvd = _key_values(entries)
    dfd_offset = HEADER.size + INDEX.size + LEVEL.size * level_count
    kvd_offset = dfd_offset + len(dfd)
    offset = kvd_offset + len(kvd)
    placement = {}
    for level in reversed(range(level_count)):
        offset = _align(offset, 8)
        placement[level] = offset
        offset += len(images[level])
    # 3. assemble
    out = bytearray(offset)
    out[: HEADER.size] = HEADER.pack(IDENTIFIER, VK_FORMAT_R16G16B16A16_SFLOAT, 2, size, size, 0, 0, 6, level_count, 0)
    out[HEADER.size : HEADER.size + INDEX.size] = INDEX.pack(dfd_offset, len(dfd), kvd_offset, len(kvd), 0, 0)
    for level in range(level_count):
        start = HEADER.size + INDEX.size + LEVEL.size * level
        out[start : start + LEVEL.size] = LEVEL.pack(placement[level], len(images[level]), len(images[level]))
        out[placement[level] : placement[level] + len(images[level])] = images[level]
    out[dfd_offset : dfd_offset + len(dfd)] = dfd
    out[kvd_offset : kvd_offset + len(kvd)] = kvd
    return bytes(out)


def write_cube_ktx2(path, mips, *, metadata=None):
    """Write ``encode_cube_ktx2(mips)`` to ``path`` atomically."""
    write_bytes_atomic(path, encode_cube_ktx2(mips, metadata=metadata))


def read_ktx2(data):
    """Parse KTX2 bytes into a dict of every header/index/DFD/KVD field plus the level images.

    Returns {'header': {...}, 'index': {...}, 'levels': [{'byteOffset', 'byteLength',
    'uncompressedByteLength'}], 'dfd': {...}, 'kvd': {key: value bytes}, 'images': [(faces, H, W, 4)
    float32 per level]}. Only uncompressed RGBA16F images are decoded.
    """
    if data[:12] != IDENTIFIER:
        raise ValueError("not a KTX2 file (bad identifier)")
    fields = HEADER.unpack_from(data, 0)
    header = dict(zip(
        ("vkFormat", "typeSize", "pixelWidth", "pixelHeight", "pixelDepth", "layerCount", "faceCount", "levelCount", "supercompressionScheme"),
        fields[1:],
    ))
    index = dict(zip(
        ("dfdByteOffset", "dfdByteLength", "kvdByteOffset", "kvdByteLength", "sgdByteOffset", "sgdByteLength"),
        INDEX.unpack_from(data, HEADER.size),
    ))
    levels = []
    for level in range(max(1, header["levelCount"])):
        offset, length, uncompressed = LEVEL.unpack_from(data, HEADER.size + INDEX.size + LEVEL.size * level)
        levels.append({"byteOffset": offset, "byteLength": length, "uncompressedByteLength": uncompressed})
    # DFD
    at = index["dfdByteOffset"]
    total, word0, word1 = struct.unpack_from("<3I", data, at)
    model, primaries, transfer, flags = data[at + 12 : at + 16]
    dims = tuple(data[at + 16 : at + 20])
    planes = tuple(data[at + 20 : at + 28])
    block_size = word1 >> 16
    samples = []
    for sample in range((block_size - 24) // 16):
        s_at = at + 28 + 16 * sample
        bit_offset, bit_length, channel_type = struct.unpack_from("<HBB", data, s_at)
        lower, upper = struct.unpack_from("<2I", data, s_at + 8)
        samples.append({
            "bitOffset": bit_offset, "bitLength": bit_length, "channelType": channel_type,
            "samplePosition": tuple(data[s_at + 4 : s_at + 8]), "sampleLower": lower, "sampleUpper": upper,
        })
    dfd = {
        "dfdTotalSize": total, "vendorId": word0 & 0x1FFFF, "descriptorType": word0 >> 17,
        "versionNumber": word1 & 0xFFFF, "descriptorBlockSize": block_size, "colorModel": model,
        "colorPrimaries": primaries, "transferFunction": transfer, "flags": flags,
        "texelBlockDimension": dims, "bytesPlane": planes, "samples": samples,
    }
    # KVD
    kvd, at, end = {}, index["kvdByteOffset"], index["kvdByteOffset"] + index["kvdByteLength"]
    order = []
    while at < end:
        (length,) = struct.unpack_from("<I", data, at)
        pair = bytes(data[at + 4 : at + 4 + length])
        key, _, value = pair.partition(b"\0")
        kvd[key.decode("utf-8")] = value
        order.append(key)
        at = _align(at + 4 + length, 4)
    # images
    images = []
    if header["vkFormat"] == VK_FORMAT_R16G16B16A16_SFLOAT and header["supercompressionScheme"] == 0:
        faces = header["faceCount"] * max(1, header["layerCount"])
        for level, entry in enumerate(levels):
            width = max(1, header["pixelWidth"] >> level)
            height = max(1, header["pixelHeight"] >> level)
            raw = np.frombuffer(data, dtype="<f2", count=faces * height * width * 4, offset=entry["byteOffset"])
            images.append(raw.reshape(faces, height, width, 4).astype(np.float32))
    return {"header": header, "index": index, "levels": levels, "dfd": dfd, "kvd": kvd, "kvd_order": order, "images": images}
