"""Blender/Cycles anchor for bench/bench_lightmap.py: a DIFFUSE bake (direct + indirect, no colour)
of baker's light-map scene into baker's atlas. Run with the bpy python, not baker's:

    $BPY_PYTHON bench/blender_lightmap.py bake --glb out/<job>/scene.glb --scene scene.json \
        --res 1024 --samples 64 --out blender_64.exr
    $BPY_PYTHON bench/blender_lightmap.py calibrate --out calibration.json

scene.json (written by bench_lightmap.py, baker's units and +Y-up coordinates):
    {"objects": {glb node name: [r, g, b] albedo}, "lights": [baker light dicts], "sky": [r, g, b] or null,
     "bounces": 1}

Set-up, in Blender's +Z-up frame (the glTF importer maps baker's (x, y, z) to (x, -z, y); the
lights get the same map):
  * every object a Diffuse BSDF (roughness 0: Lambert) of its baker albedo, the importer's unlit
    material replaced; the bake goes into the second UV map (glTF TEXCOORD_1 = baker's atlas);
  * sun: strength = baker irradiance (W/m^2), angle = apparent diameter, colour; rect -> area light,
    RECTANGLE of the same size and frame (size_x along baker's t, size_y along -b), power
    P = pi * A * L (Cycles: L = P / (pi A) for a one-sided area light, spread 180 deg); sky -> world
    Background colour, strength 1;
  * Cycles CPU, max_bounces = diffuse_bounces = bounces (glossy/transmission/volume 0), no clamping,
    light threshold 0, no adaptive sampling, no denoising, margin 0.
DIFFUSE with pass_filter {DIRECT, INDIRECT} and no COLOR is the diffuse light divided by the albedo:
Lambert's albedo * E / pi over the albedo = E / pi. This script writes the bake times pi (= E), so
the EXR is directly comparable with baker's lightmap.exr; `calibrate` checks that factor against
closed forms (a sun at 35 deg, a rect above a plane, a constant sky) before it is trusted.
Times printed: the bpy.ops.object.bake() call (Cycles sync, BVH, sampling) and the process so far.
"""
import argparse, json, math, os, sys, time

PROCESS_START = time.perf_counter()

import numpy as np
import bpy
from mathutils import Matrix

C = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])  # baker +Y up -> Blender +Z up (the glTF importer's map)


def log(*a):
    print(*a, flush=True)


def basis(n):
    """baker.conventions.orthonormal_basis for one unit vector: t, b with t x b = n."""
    x, y, z = n
    sign = 1.0 if z >= 0 else -1.0
    a = -1.0 / (sign + z)
    c = x * y * a
    return np.array([1.0 + sign * x * x * a, sign * c, -sign * x]), np.array([c, sign + y * y * a, -y])


def place(ob, position, columns):
    """Object matrix from a baker-frame position and rotation columns (X, Y, Z axes)."""
    m = np.eye(4)
    m[:3, :3] = C @ np.stack(columns, axis=1)
    m[:3, 3] = C @ np.asarray(position, float)
    ob.matrix_world = Matrix(m.tolist())


def unit(v):
    v = np.asarray(v, float)
    return v / np.linalg.norm(v)


def add_light(light):
    kind = light["type"]
    colour = tuple(light.get("color", (1, 1, 1)))
    if kind == "sun":
        data = bpy.data.lights.new("sun", "SUN")
        data.energy = light["irradiance"]
        data.angle = math.radians(light["angle"])
        d = unit(light["direction"])  # travel direction = the light's -Z
        t, b = basis(-d)
        columns, position = (t, b, -d), (0, 0, 0)
    elif kind == "rect":
        data = bpy.data.lights.new("rect", "AREA")
        data.shape = "RECTANGLE"
        data.size, data.size_y = light["size"]
        data.energy = math.pi * light["size"][0] * light["size"][1] * light["radiance"]
        if light.get("two_sided"):
            raise SystemExit("two-sided rect lights have no Blender area-light equivalent here")
        f = unit(light["direction"])
        t, b = basis(f)
        columns, position = (t, -b, -f), light["position"]  # emits along its -Z = f; t x -b = -f
    else:
        raise SystemExit(f"light type {kind} is not mapped to Blender by this script")
    data.color = colour
    data.use_shadow = True
    ob = bpy.data.objects.new(data.name, data)
    bpy.context.scene.collection.objects.link(ob)
    place(ob, position, columns)
    return ob


def setup_render(samples, bounces, sky):
    sc = bpy.context.scene
    sc.render.engine = "CYCLES"
    cy = sc.cycles
    cy.device = "CPU"
    cy.samples = samples
    cy.use_adaptive_sampling = False
    cy.use_denoising = False
    cy.max_bounces = bounces
    cy.diffuse_bounces = bounces
    cy.glossy_bounces = cy.transmission_bounces = cy.volume_bounces = cy.transparent_max_bounces = 0
    cy.sample_clamp_direct = cy.sample_clamp_indirect = 0.0
    cy.light_sampling_threshold = 0.0
    cy.seed = 0
    sc.render.threads_mode = "AUTO"
    world = bpy.data.worlds.new("World")
    sc.world = world
    if world.node_tree is None:
        world.use_nodes = True
    bg = world.node_tree.nodes.get("Background")
    bg.inputs["Color"].default_value = (*(sky or (0, 0, 0)), 1)
    bg.inputs["Strength"].default_value = 1.0 if sky else 0.0
    bk = sc.render.bake
    bk.use_pass_direct, bk.use_pass_indirect, bk.use_pass_color = True, True, False
    bk.margin = 0
    bk.use_clear = True
    bk.target = "IMAGE_TEXTURES"
    return sc


def diffuse_material(name, albedo, image):
    mat = bpy.data.materials.new(name)
    mat.use_nodes = True
    nt = mat.node_tree
    nt.nodes.clear()
    out = nt.nodes.new("ShaderNodeOutputMaterial")
    bsdf = nt.nodes.new("ShaderNodeBsdfDiffuse")
    bsdf.inputs["Color"].default_value = (*albedo, 1)
    bsdf.inputs["Roughness"].default_value = 0.0
    nt.links.new(bsdf.outputs["BSDF"], out.inputs["Surface"])
    tex = nt.nodes.new("ShaderNodeTexImage")
    tex.image = image
    nt.nodes.active = tex
    return mat


def bake(objects, image, uv_layer):
    """DIFFUSE (direct + indirect, no colour) of every object into image: (H, W, 3) float64 E
    (the pass times pi), row 0 = top (v = 1), and the bake call's seconds."""
    bpy.ops.object.select_all(action="DESELECT")
    for ob in objects:
        ob.select_set(True)
    bpy.context.view_layer.objects.active = objects[0]
    began = time.perf_counter()
    result = bpy.ops.object.bake(type="DIFFUSE", pass_filter={"DIRECT", "INDIRECT"}, margin=0, use_clear=True,
                                 uv_layer=uv_layer, target="IMAGE_TEXTURES")
    seconds = time.perf_counter() - began
    if result != {"FINISHED"}:
        raise SystemExit(f"bake failed: {result}")
    w, h = image.size
    px = np.empty(w * h * 4, np.float32)
    image.pixels.foreach_get(px)
    return px.reshape(h, w, 4)[::-1, :, :3].astype(np.float64) * math.pi, seconds


def new_image(name, res):
    image = bpy.data.images.new(name, res, res, alpha=False, float_buffer=True)
    image.colorspace_settings.name = "Non-Color"
    return image


def save_exr(image, path, energy):
    """The E image (row 0 = top) as a float32 EXR written by Blender."""
    flat = np.concatenate([energy[::-1], np.ones(energy.shape[:2] + (1,))], axis=2).astype(np.float32).ravel()
    image.pixels.foreach_set(flat)
    image.filepath_raw = os.path.abspath(path)
    settings = bpy.context.scene.render.image_settings
    settings.file_format = "OPEN_EXR"
    settings.color_depth = "32"
    settings.exr_codec = "ZIP"
    image.save_render(os.path.abspath(path))


# ----------------------------------------------------------------------------- the scene bake
def cmd_bake(a):
    spec = json.load(open(a.scene))
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.import_scene.gltf(filepath=os.path.abspath(a.glb))
    setup_render(a.samples, spec["bounces"], spec["sky"])
    image = new_image("lightmap", a.res)
    objects = []
    for ob in [o for o in bpy.data.objects if o.type == "MESH"]:
        if ob.name not in spec["objects"]:
            raise SystemExit(f"{ob.name}: not in {a.scene}")
        if len(ob.data.uv_layers) < 2:
            raise SystemExit(f"{ob.name}: no second UV map (TEXCOORD_1)")
        ob.data.materials.clear()
        ob.data.materials.append(diffuse_material(ob.name, spec["objects"][ob.name], image))
        objects.append(ob)
    uv_layers = {ob.data.uv_layers[1].name for ob in objects}
    if len(uv_layers) != 1:
        raise SystemExit(f"the objects' second UV maps have different names: {uv_layers}")
    for light in spec["lights"]:
        add_light(light)
    energy, seconds = bake(objects, image, uv_layers.pop())
    save_exr(image, a.out, energy)
    result = {"samples": a.samples, "res": a.res, "bake_s": seconds, "process_s_before_exit": time.perf_counter() - PROCESS_START,
              "threads": bpy.context.scene.render.threads, "blender": bpy.app.version_string, "exr": os.path.abspath(a.out)}
    log("BLENDER_RESULT " + json.dumps(result))


# ----------------------------------------------------------------------------- calibration
def plane(size):
    """A size x size plane at z = 0 (Blender frame), normal +Z, one UV map spanning [0, 1]^2."""
    bpy.ops.mesh.primitive_plane_add(size=size, location=(0, 0, 0))
    ob = bpy.context.active_object
    return ob


def corner_form_factor(a, b, d):
    """Form factor (x pi = E / L) of an a x b rectangle parallel to a receiver at height d, the
    receiver point under one corner; odd in a and b, so signed corners add up any rectangle."""
    ra, rb = math.hypot(a, d), math.hypot(b, d)
    return (a / ra * math.atan(b / ra) + b / rb * math.atan(a / rb)) / (2 * math.pi)


def cmd_calibrate(a):
    res, samples = 32, a.samples
    cases = []
    # 1. sun at 35 deg from the normal: E = irradiance cos 35
    # 2. a rect 0.6 x 0.4 facing down at height 1 above the plane's centre, the plane 0.1 wide: E = pi L F
    # 3. a constant sky: E = pi L
    s35 = math.radians(35)
    sun = {"type": "sun", "direction": [math.sin(s35), -math.cos(s35), 0.0], "irradiance": 3.0, "angle": 0.53}
    rect = {"type": "rect", "position": [0, 1.0, 0], "direction": [0, -1, 0], "size": [0.6, 0.4], "radiance": 4.0}
    rect_e = math.pi * 4.0 * 4 * corner_form_factor(0.3, 0.2, 1.0)
    for name, lights, sky, size, expected in (
            ("sun 35 deg, 3 W/m^2", [sun], None, 1.0, 3.0 * math.cos(s35)),
            ("rect 0.6 x 0.4 at 1, L = 4", [rect], None, 0.02, rect_e),
            ("sky L = (0.2, 0.3, 0.5)", [], (0.2, 0.3, 0.5), 1.0, None)):
        bpy.ops.wm.read_factory_settings(use_empty=True)
        setup_render(samples, 1, sky)
        image = new_image("calibration", res)
        ob = plane(size)
        ob.data.materials.append(diffuse_material("plane", (0.5, 0.5, 0.5), image))
        for light in lights:
            add_light(light)
        energy, seconds = bake([ob], image, ob.data.uv_layers[0].name)
        inner = energy[2:-2, 2:-2].reshape(-1, 3)
        measured = inner.mean(axis=0)
        want = np.array([expected] * 3) if expected is not None else math.pi * np.array(sky)
        cases.append({"case": name, "expected_E": want.tolist(), "measured_E": measured.tolist(),
                      "ratio": (measured / want).tolist(), "per_texel_rel_std": float((inner / want).std()),
                      "bake_s": seconds})
        log(f"[calibrate] {name}: E expected {np.round(want, 4).tolist()}, Blender pass x pi {np.round(measured, 4).tolist()},"
            f" ratio {np.round(measured / want, 4).tolist()}")
    json.dump({"factor": "Blender DIFFUSE (direct+indirect, no colour) x pi = E", "samples": samples, "res": res,
               "cases": cases}, open(a.out, "w"), indent=1)


def main(argv):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="command", required=True)
    b = sub.add_parser("bake")
    b.add_argument("--glb", required=True)
    b.add_argument("--scene", required=True)
    b.add_argument("--res", type=int, required=True)
    b.add_argument("--samples", type=int, required=True)
    b.add_argument("--out", required=True)
    c = sub.add_parser("calibrate")
    c.add_argument("--samples", type=int, default=256)
    c.add_argument("--out", required=True)
    a = ap.parse_args(argv)
    (cmd_bake if a.command == "bake" else cmd_calibrate)(a)


if __name__ == "__main__":
    main(sys.argv[1:])
