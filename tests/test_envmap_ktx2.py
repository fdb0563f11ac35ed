"""The KTX2 writer, read back field by field against the KTX 2.0 specification (Khronos)."""

import numpy as np
import pytest

from baker.envmap import ktx2


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    rng = np.random.default_rng(0)
    mips = [rng.random((6, n, n, 3)).astype(np.float32) * 10 for n in (8, 4, 2, 1)]
    path = tmp_path_factory.mktemp("ktx") / "cube.ktx2"
    ktx2.write_cube_ktx2(path, mips, metadata={"baker:roughness": "0 0.333 0.667 1"})
    return mips, path.read_bytes()


def test_identifier_and_header(written):
    mips, data = written
    parsed = ktx2.read_ktx2(data)
    assert data[:12] == bytes([0xAB, 0x4B, 0x54, 0x58, 0x20, 0x32, 0x30, 0xBB, 0x0D, 0x0A, 0x1A, 0x0A])  # «KTX 20»\r\n\x1A\n
    assert parsed["header"] == {
        "vkFormat": 97,  # VK_FORMAT_R16G16B16A16_SFLOAT
        "typeSize": 2,  # bytes of the format's basic type (half)
        "pixelWidth": 8, "pixelHeight": 8,
        "pixelDepth": 0,  # 0 for a 2D/cube texture
        "layerCount": 0,  # not an array
        "faceCount": 6,  # cube map
        "levelCount": 4,
        "supercompressionScheme": 0,
    }


def test_index_and_level_index(written):
    mips, data = written
    parsed = ktx2.read_ktx2(data)
    index = parsed["index"]
    # the DFD follows the header (48 bytes), the index (32) and the level index (24 per level)
    assert index["dfdByteOffset"] == 48 + 32 + 24 * 4
    assert index["dfdByteLength"] == 4 + 24 + 16 * 4
    assert index["kvdByteOffset"] == index["dfdByteOffset"] + index["dfdByteLength"]
    assert index["sgdByteOffset"] == 0 and index["sgdByteLength"] == 0  # no supercompression global data
    levels = parsed["levels"]
    for level, entry in enumerate(levels):
        size = 8 >> level
        assert entry["byteLength"] == 6 * size * size * 8 == entry["uncompressedByteLength"]
        assert entry["byteOffset"] % 8 == 0  # lcm(texel block size 8, 4)
        assert entry["byteOffset"] >= index["kvdByteOffset"] + index["kvdByteLength"]
    # mip data is stored smallest level first, contiguous up to the 8-byte alignment, ending the file
    offsets = [entry["byteOffset"] for entry in levels]
    assert offsets == sorted(offsets, reverse=True)
    for small, large in zip(levels[:0:-1], levels[-2::-1]):
        assert large["byteOffset"] - (small["byteOffset"] + small["byteLength"]) < 8
    assert levels[0]["byteOffset"] + levels[0]["byteLength"] == len(data)


def test_data_format_descriptor(written):
    _, data = written
    dfd = ktx2.read_ktx2(data)["dfd"]
    assert dfd["dfdTotalSize"] == 92
    assert (dfd["vendorId"], dfd["descriptorType"], dfd["versionNumber"], dfd["descriptorBlockSize"]) == (0, 0, 2, 88)
    assert (dfd["colorModel"], dfd["colorPrimaries"], dfd["transferFunction"], dfd["flags"]) == (1, 1, 1, 0)  # RGBSDA, BT709, linear
    assert dfd["texelBlockDimension"] == (0, 0, 0, 0) and dfd["bytesPlane"] == (8, 0, 0, 0, 0, 0, 0, 0)
    for index, (sample, channel) in enumerate(zip(dfd["samples"], (0, 1, 2, 15))):
        assert sample["bitOffset"] == 16 * index and sample["bitLength"] == 15
        assert sample["channelType"] == channel | 0x80 | 0x40  # FLOAT | SIGNED
        assert sample["samplePosition"] == (0, 0, 0, 0)
        assert (sample["sampleLower"], sample["sampleUpper"]) == (0xBF800000, 0x3F800000)  # -1.0f, 1.0f


def test_key_value_data(written):
    _, data = written
    parsed = ktx2.read_ktx2(data)
    kvd = parsed["kvd"]
    assert parsed["kvd_order"] == sorted(parsed["kvd_order"])  # sorted by key bytes
    assert kvd["KTXorientation"] == b"rd\0"
    assert kvd["KTXwriter"].startswith(b"baker ") and kvd["KTXwriter"].endswith(b"\0")
    assert kvd["baker:roughness"] == b"0 0.333 0.667 1\0"
    assert parsed["index"]["kvdByteLength"] % 4 == 0


def test_images_round_trip(written):
    """Pixels come back as written, faces in order +X -X +Y -Y +Z -Z, alpha 1, to half precision (2^-11)."""
    mips, data = written
    images = ktx2.read_ktx2(data)["images"]
    for faces, image in zip(mips, images):
        assert image.shape == faces.shape[:3] + (4,)
        assert np.allclose(image[..., :3], faces, rtol=2**-10, atol=0)
        assert (image[..., 3] == 1).all()


def test_rejects_a_broken_chain():
    with pytest.raises(ValueError, match="mip 1"):
        ktx2.encode_cube_ktx2([np.zeros((6, 8, 8, 3)), np.zeros((6, 3, 3, 3))])
