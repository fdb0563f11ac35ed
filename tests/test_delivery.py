"""Delivery (baker.delivery, baker.io.images): the colour-space tags every PNG and EXR carries, read
back by a parser of our own, OpenImageIO and Pillow; the ordered dither of the GLB's 8-bit textures
against rounding and truncation; channel packs and the GLB's ORM texture; file naming (the painter
preset) through the bake, verify, up-to-date and chart paths; and the config errors."""

import struct

import numpy as np
import pytest
import yaml
from fixtures import grid, sines, write_obj
from PIL import Image
from test_images import _chunks as png_chunks
from test_images import _decode

from baker.chart import sweep_job
from baker.config import Config, load_config
from baker.errors import ConfigError, ImageError
from baker.io.gltf import read_glb
from baker.io.images import (
    CICP,
    REC709_CHROMATICITIES,
    dither_to_8bit,
    read_image,
    read_metadata,
    write_image,
)
from baker.pipeline import run_job, up_to_date, verify_job

# ----------------------------------------------------------------------------------------------
# colour spaces


def png_colour(data):
    """The colour chunks of a PNG by the specification: {cICP: 4 ints, sRGB: intent, gAMA: float,
    cHRM: 8 floats}, and whether each came before the first IDAT (the specification's order)."""
    chunks = png_chunks(data)
    first_idat = [tag for tag, _ in chunks].index(b"IDAT")
    found = {}
    for index, (tag, body) in enumerate(chunks):
        value = {b"cICP": lambda: tuple(body), b"sRGB": lambda: body[0],
                 b"gAMA": lambda: struct.unpack(">I", body)[0] / 100000,
                 b"cHRM": lambda: tuple(v / 100000 for v in struct.unpack(">8I", body))}.get(tag)
        if value is not None:
            assert index < first_idat, f"{tag} after IDAT"
            found[tag.decode()] = value()
    return found


def exr_attributes(data):
    """{name: (type, raw bytes)} of an OpenEXR file's header (single part), by the file layout:
    magic, version, then name\\0 type\\0 size value ... up to an empty name."""
    assert struct.unpack_from("<I", data)[0] == 20000630
    attributes, i = {}, 8
    while data[i] != 0:
        name_end = data.index(b"\0", i)
        type_end = data.index(b"\0", name_end + 1)
        (size,) = struct.unpack_from("<i", data, type_end + 1)
        start = type_end + 5
        attributes[data[i:name_end].decode()] = (data[name_end + 1:type_end].decode(), data[start:start + size])
        i = start + size
    return attributes


@pytest.mark.parametrize("fmt", ["png8", "png16"])
@pytest.mark.parametrize("channels", [1, 3, 4])
@pytest.mark.parametrize("colour", ["linear", "srgb"])
def test_png_carries_its_colour_space(tmp_path, fmt, channels, colour):
    path = tmp_path / "x.png"
    write_image(path, np.random.default_rng(0).random((9, 7, channels)), fmt=fmt, colour=colour)
    found = png_colour(path.read_bytes())
    # our parser: cICP primaries BT.709 (1), transfer linear (8) / sRGB (13), RGB matrix (0), full range
    assert found["cICP"] == {"linear": (1, 8, 0, 1), "srgb": (1, 13, 0, 1)}[colour] == CICP[colour]
    assert found["gAMA"] == {"linear": 1.0, "srgb": 0.45455}[colour]
    np.testing.assert_allclose(found["cHRM"], REC709_CHROMATICITIES, atol=1e-5)
    assert ("sRGB" in found) == (colour == "srgb") and found.get("sRGB", 0) == 0  # perceptual intent
    # OpenImageIO: its colour space name, and cICP as it reads it
    meta = read_metadata(path)
    assert meta["oiio:ColorSpace"] == {"linear": "lin_rec709_scene", "srgb": "srgb_rec709_scene"}[colour]
    assert tuple(meta["CICP"]) == CICP[colour]
    # Pillow: gAMA, and the sRGB chunk
    with Image.open(path) as image:
        assert image.info["gamma"] == pytest.approx(found["gAMA"])
        assert ("srgb" in image.info) == (colour == "srgb")


@pytest.mark.parametrize("fmt", ["exr", "exr32"])
def test_exr_carries_rec709_chromaticities(tmp_path, fmt):
    path = tmp_path / "x.exr"
    write_image(path, np.full((4, 5, 3), 0.25), fmt=fmt)
    kind, raw = exr_attributes(path.read_bytes())["chromaticities"]
    assert kind == "chromaticities" and len(raw) == 32
    np.testing.assert_allclose(struct.unpack("<8f", raw), REC709_CHROMATICITIES, atol=1e-7)
    np.testing.assert_allclose(read_metadata(path)["chromaticities"], REC709_CHROMATICITIES, atol=1e-7)


def test_srgb_exr_is_refused(tmp_path):
    with pytest.raises(ImageError, match="x.exr: colour space 'srgb' cannot be written as exr"):
        write_image(tmp_path / "x.exr", np.zeros((2, 2, 3)), fmt="exr", colour="srgb")


def test_lightmap_display_is_srgb_and_its_maps_linear(tmp_path):
    """The light map's display.png (albedo x E / pi, sRGB-encoded) is tagged sRGB; its EXRs linear Rec. 709."""
    mesh = grid(4)
    write_obj(tmp_path / "grid.obj", mesh["positions"], mesh["faces"], mesh["uv"])
    job = Config.model_validate({"jobs": [{
        "name": "lm", "type": "lightmap", "size": 16, "samples": 4, "light_samples": 1,
        "objects": [{"mesh": "grid.obj"}], "lights": [{"type": "sun", "direction": [0, 0, -1]}]}]}).jobs[0]
    run_job(job, base_dir=tmp_path, out_dir=tmp_path / "lm")
    found = png_colour((tmp_path / "lm" / "display.png").read_bytes())
    assert found["cICP"] == (1, 13, 0, 1) and found["sRGB"] == 0 and found["gAMA"] == 0.45455
    assert read_metadata(tmp_path / "lm" / "display.png")["oiio:ColorSpace"] == "srgb_rec709_scene"
    for name in ("lightmap.exr", "position.exr"):
        np.testing.assert_allclose(read_metadata(tmp_path / "lm" / name)["chromaticities"], REC709_CHROMATICITIES,
                                   atol=1e-7)


# ----------------------------------------------------------------------------------------------
# the ordered dither


MASTER_LSB = 255 / 65535 / 2  # the 16-bit master's rounding, in 8-bit steps


def test_dither_preserves_a_constant_over_each_tile():
    """Over a 16 x 16 tile of a constant c the dither's mean is c within 1/512 of a step (its
    thresholds are the 256 values (m + 0.5)/256), plus the master's rounding; rounding is off by
    up to 0.5 step, truncation by up to 1."""
    for c in np.linspace(0.0, 1.0, 1001):
        tile = dither_to_8bit(np.full((16, 16), c)).astype(np.float64)
        assert abs(tile.mean() - 255 * c) <= 1 / 512 + MASTER_LSB + 1e-9, c


def test_dither_keeps_a_ramp_free_of_bands_that_rounding_and_truncation_make():
    """A smooth ramp over 26 8-bit steps (0.2 -> 0.3 across 4096 columns, 64 rows). Low-frequency
    error (what bands are) = the mean over each 16 x 16 tile against the ramp's, in 8-bit steps
    (LSB). Rounding leaves up to 0.5 LSB there (a staircase), truncation 1 LSB (and a 0.5 LSB mean
    bias). The dither: within 1/512 + the ramp's rise over a tile (0.1 LSB: the texels of a tile
    differ) + the master's rounding, bound; measured 0.022 LSB; every texel within 1 LSB."""
    ramp = np.tile(np.linspace(0.2, 0.3, 4096), (64, 1))
    exact = ramp * 255.0
    dithered = dither_to_8bit(ramp)[..., 0].astype(np.float64)
    rounded, truncated = np.rint(exact), np.floor(exact)

    def tile_error(q):
        return np.abs((q - exact).reshape(4, 16, 256, 16).mean(axis=(1, 3))).max()

    rise = exact[0, 15] - exact[0, 0]
    assert np.abs(dithered - exact).max() < 1.0  # every texel within one step
    assert tile_error(dithered) <= 1 / 512 + rise + MASTER_LSB and tile_error(dithered) < 0.03
    assert tile_error(rounded) > 0.45 and tile_error(truncated) > 0.9  # what the dither removes
    assert abs((dithered - exact).mean()) < 1e-3 and abs((truncated - exact).mean()) > 0.45
    # no step between neighbouring tile means beyond the ramp's own over a tile (+ twice the tile error);
    # rounding's staircase steps by a whole LSB
    means = dithered.reshape(4, 16, 256, 16).mean(axis=(1, 3))
    slope = exact[0, 16] - exact[0, 0]
    assert np.abs(np.diff(means, axis=1)).max() <= slope + 2 * 0.03
    assert np.abs(np.diff(rounded.reshape(4, 16, 256, 16).mean(axis=(1, 3)), axis=1)).max() > 0.5


def test_dither_is_exact_on_8_bit_values_and_deterministic():
    values = np.random.default_rng(1).integers(0, 256, (37, 41, 3)) / 255.0
    assert np.array_equal(dither_to_8bit(values), np.rint(values * 255).astype(np.uint8))
    smooth = np.random.default_rng(2).random((37, 41, 3))
    assert np.array_equal(dither_to_8bit(smooth), dither_to_8bit(smooth.copy()))
    assert dither_to_8bit(np.array([[-0.5, 1.5]])).tolist() == [[[0], [255]]]  # clipped


# ----------------------------------------------------------------------------------------------
# a bake: packs, the GLB's textures, naming


@pytest.fixture(scope="module")
def meshes(tmp_path_factory):
    """A flat 4 x 4 low-poly under a sine-displaced 32 x 32 high-poly over the unit square."""
    folder = tmp_path_factory.mktemp("delivery")
    low, high = grid(4), grid(32, lambda x, y: sines(x, y, amplitude=0.05))
    write_obj(folder / "low.obj", low["positions"], low["faces"], low["uv"])
    write_obj(folder / "high.obj", high["positions"], high["faces"], high["uv"])
    return folder


def bake_job(folder, name, **fields):
    data = {"name": name, "type": "bake", "low": "low.obj", "high": "high.obj", "size": 64, "supersample": 1,
            "padding": 2, "maps": {"normal": {}, "ao": {"samples": 8}}, **fields}
    job = Config.model_validate({"jobs": [data]}).jobs[0]
    return job, run_job(job, base_dir=folder, out_dir=folder / name)


def decode_png(data):
    """(H, W, C) ints and bit depth of PNG bytes, by tests/test_images.py's decoder (the specification's
    unfiltering; Pillow reads 16-bit colour as 8-bit)."""
    return _decode(data), png_chunks(data)[0][1][8]


def test_glb_embeds_8_bit_dithered_textures_of_the_masters(meshes):
    """The 16-bit normal map's GLB texture is its master dithered to 8 bits (decoded: exactly
    dither_to_8bit of the master read back); the 8-bit AO master's values are embedded as they are.
    Neither carries colour chunks (glTF's slot says the encoding)."""
    job, report = bake_job(meshes, "plain")
    out = meshes / "plain"
    textures = read_glb(out / "mesh.glb")["textures"]
    assert png_chunks((out / "normal.png").read_bytes())[0][1][8] == 16  # the master stays 16-bit
    embedded, depth = decode_png(textures["normalTexture"])
    assert depth == 8 and png_colour(textures["normalTexture"]) == {}
    assert np.array_equal(embedded, dither_to_8bit(read_image(out / "normal.png")))
    master = read_image(out / "normal.png")[..., :3] * 255.0
    assert np.abs(embedded - master).max() < 1.0 and 0 < np.mean(embedded != np.rint(master))
    ao, depth = decode_png(textures["occlusionTexture"])
    assert depth == 8 and png_colour(textures["occlusionTexture"]) == {}
    assert np.array_equal(ao, decode_png((out / "ao.png").read_bytes())[0])


def test_orm_pack_is_one_png_referenced_as_occlusion_and_metallic_roughness(meshes):
    import pygltflib

    pack = {"orm": {"r": "ao", "g": 0.5, "b": 0}, "mix": {"r": "normal.g", "g": "ao", "b": 1, "a": 0.25,
                                                       "format": "png8"}, "flat": {"g": 0.25}}
    job, report = bake_job(meshes, "packed", pack=pack)
    out = meshes / "packed"
    assert report["outputs"]["orm"] == "orm.png" and report["outputs"]["mix"] == "mix.png"
    ao, normal = read_image(out / "ao.png")[..., 0], read_image(out / "normal.png")
    orm, depth = decode_png((out / "orm.png").read_bytes())
    assert depth == 16 and orm.shape[2] == 3
    # the AO bake's values at 16 bits (the 8-bit ao.png master rounds them to 8)
    assert np.abs(orm[..., 0] / 65535.0 - ao).max() <= 0.5 / 255 + 0.5 / 65535 + 1e-6
    assert (orm[..., 1] == 32768).all() and (orm[..., 2] == 0).all()  # rint(0.5 * 65535), 0
    mix, depth = decode_png((out / "mix.png").read_bytes())
    assert depth == 8 and mix.shape[2] == 4
    assert np.abs(mix[..., 0] / 255.0 - normal[..., 1]).max() <= 0.5 / 255 + 0.5 / 65535 + 1e-6
    assert (mix[..., 2] == 255).all() and (mix[..., 3] == 64).all()
    flat, _ = decode_png((out / "flat.png").read_bytes())  # constants only: the job's size, r = b = 0
    assert flat.shape == (64, 64, 3) and (flat[..., 1] == 16384).all() and not flat[..., [0, 2]].any()
    assert report["metrics"]["pack"] == {"orm": {"clipped_texels": {}}, "mix": {"clipped_texels": {}},
                                         "flat": {"clipped_texels": {}}}
    gltf = pygltflib.GLTF2().load(str(out / "mesh.glb"))
    material = gltf.materials[0]
    pbr = material.pbrMetallicRoughness
    assert material.occlusionTexture.index == pbr.metallicRoughnessTexture.index  # one texture, one image
    assert len(gltf.images) == 2 and len(gltf.textures) == 2  # the normal map and the ORM pack
    assert pbr.metallicFactor == 1.0 and pbr.roughnessFactor == 1.0
    embedded, depth = decode_png(read_glb(out / "mesh.glb")["textures"]["occlusionTexture"])
    assert depth == 8 and np.array_equal(embedded, dither_to_8bit(orm / 65535.0))
    assert embedded[..., 1].mean() == pytest.approx(127.5, abs=0.01)  # 0.5 dithered: half 127, half 128


def test_a_pack_of_a_map_in_mesh_units_is_clipped_counted_and_warned_of(meshes):
    """displacement is in mesh units (here within +-0.05 around 0): its negative half clips to 0."""
    job, report = bake_job(meshes, "clipped", maps={"displacement": {}}, pack={"d": {"r": "displacement"}})
    displacement = read_image(meshes / "clipped" / "displacement.exr")[..., 0]
    count = report["metrics"]["pack"]["d"]["clipped_texels"]["r"]
    assert count == int(((displacement < 0) | (displacement > 1)).sum()) > 0
    assert any(w.startswith(f"pack.d.r: {count} texels of displacement lie outside [0, 1]") for w in report["warnings"])


def test_painter_naming_through_bake_verify_up_to_date_and_chart(meshes):
    """naming: painter gives the names Painter auto-assigns; verify, the up-to-date check and chart
    find them through report.json; another naming re-bakes."""
    job, report = bake_job(meshes, "asset", naming="painter", pack={"orm": {"r": "ao", "g": 0.5, "b": 0}})
    out = meshes / "asset"
    assert report["outputs"] == {"normal": "asset_normal_base.png", "ao": "asset_ambient_occlusion.png",
                                 "orm": "asset_orm.png", "mesh": "mesh.glb"}
    assert all((out / file).is_file() for file in report["outputs"].values())
    assert not (out / "normal.png").exists()
    result = verify_job(job, base_dir=meshes, out_dir=out)
    assert not result["errors"] and {c["map"] for c in result["checks"]} >= {"normal", "ao"}
    assert up_to_date(job, base_dir=meshes, out_dir=out) is not None
    renamed = Config.model_validate({"jobs": [{**job.model_dump(mode="json", exclude_unset=True),
                                               "naming": "{job}_{map}"}]}).jobs[0]
    assert up_to_date(renamed, base_dir=meshes, out_dir=out) is None
    chart = sweep_job(job, ["maps", "ao", "samples"], [2, 8], base_dir=meshes, out_dir=out)
    assert set(chart["errors"]) == {"normal", "ao", "orm"} and chart["errors"]["ao"][0] > 0


def test_naming_templates_render_each_output_apart(meshes):
    job, report = bake_job(meshes, "templated", naming="{job}_{map}", maps={"ao": {"samples": 4}})
    assert report["outputs"]["ao"] == "templated_ao.png"


# ----------------------------------------------------------------------------------------------
# config errors


@pytest.mark.parametrize("fields, message", [
    ({"pack": {"orm": {"r": "ao", "g": "roughness", "b": 0}}},
     "pack.orm.g: 'roughness' is not a map this job bakes (maps: normal, ao) nor a number in [0, 1] "
     "(roughness and metallic are not baked: give a number in [0, 1])"),
    ({"pack": {"orm": {"r": "curvature"}}}, "pack.orm.r: 'curvature' is not a map this job bakes"),
    ({"pack": {"orm": {"r": "normal"}}}, "pack.orm.r: normal has 3 channels: pick one, e.g. normal.r"),
    ({"pack": {"orm": {"r": "normal.w"}}}, "pack.orm.r: 'normal.w': normal has the channels r, g, b"),
    ({"pack": {"orm": {"r": "ao.g"}}}, "pack.orm.r: 'ao.g': ao has the channels r"),
    ({"pack": {"orm": {"g": 1.5}}}, "pack.orm.g: 1.5 is outside [0, 1]"),
    ({"pack": {"orm": {}}}, "pack.orm: give at least one of r, g, b, a"),
    ({"pack": {"normal": {"r": "ao"}}}, "pack.normal: a pack's name is its output's name"),
    ({"pack": {"orm": {"x": "ao"}}}, "pack.orm.x: unknown key"),
    ({"pack": {"orm": {"r": "ao", "format": "exr"}}}, "pack.orm.format: 'exr' is not one of png8, png16"),
    ({"naming": "{job}"}, "naming: '{job}': the template must contain {map} or {painter}"),
    ({"naming": "{job}_{mesh}"}, "naming: '{job}_{mesh}': a template's fields are {job}, {map}, {painter}"),
    ({"naming": "out/{map}"}, "naming: 'out/{map}': file names may hold letters, digits"),
    ({"naming": "painter", "pack": {"normal_base": {"r": "ao"}}},
     "naming: 'painter' gives two outputs the file name 'a_normal_base'; rename the pack"),
])
def test_delivery_config_errors_name_the_field(tmp_path, fields, message):
    lines = ["jobs:", "  - name: a", "    type: bake", "    low: low.obj", "    maps: {normal: {}, ao: {}}"]
    path = tmp_path / "bake.yaml"
    path.write_text("\n".join(lines) + "\n" + yaml.safe_dump(fields, default_flow_style=False).replace(
        "\n", "\n    ").join(["    ", ""]).rstrip() + "\n")
    with pytest.raises(ConfigError) as error:
        load_config(path)
    assert str(path) in str(error.value) and message in str(error.value), str(error.value)
