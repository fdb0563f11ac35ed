"""Shared test helpers: the project's paths, the one grid builder, analytic height fields, an OBJ
writer, an angle metric and an independent glTF reader. Test modules import these from here only
(never from one another or from conftest, which keeps only pytest hooks and fixtures)."""

from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "tests" / "data"
SAMPLES = ROOT / "sample_meshes"
HDRI = DATA / "hdri"


# ----------------------------------------------------------------------------------------------
# meshes

def grid(n=8, height_field=None, x0=0.0, x1=1.0, *, diagonals="parallel", face_order="halves", up_normals=False):
    """An n x n quad grid over [x0, x1] x [0, 1] in z = height_field(x, y), split into triangles.

    Vertex k = row * (n + 1) + col lies at x = x0 + (x1 - x0) col / n, y = row / n. Cell (row, col)
    has corners a = k(row, col), b = a + 1, d = a + n + 1, e = a + n + 2.

    height_field : None (flat, z = 0) or f(x, y) -> (h, dh/dx, dh/dy).
    diagonals : 'parallel': every cell is (a, b, e), (a, e, d); 'alternating': cells with an even
        row + col are (a, b, d), (b, e, d) instead, the others as 'parallel'.
    face_order : 'halves': every cell's first triangle (cells row by row), then every cell's second;
        'cells': each cell's two triangles together, cells row by row.
    up_normals : normals exactly (0, 0, 1) (flat grids only); otherwise the analytic unit normals
        normalize(-dh/dx, -dh/dy, 1), which for a flat grid are (-0.0, -0.0, 1).

    Returns dict positions (V, 3), faces (F, 3), normals (V, 3), uv (V, 2) = ((x - x0) / (x1 - x0), y),
    tangents (V, 4) along +x (w = +1).
    """
    i, j = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
    x = x0 + (x1 - x0) * j.ravel() / n
    y = i.ravel() / n
    if height_field is None:
        z, zx, zy = np.zeros_like(x), np.zeros_like(x), np.zeros_like(x)
    else:
        z, zx, zy = height_field(x, y)
    a = (i[:-1, :-1] * (n + 1) + j[:-1, :-1]).ravel()
    b, d, e = a + 1, a + n + 1, a + n + 2
    first, second = np.stack([a, b, e], -1), np.stack([a, e, d], -1)
    if diagonals == "alternating":
        even = ((i[:-1, :-1] + j[:-1, :-1]) % 2 == 0).ravel()
        first[even], second[even] = np.stack([a, b, d], -1)[even], np.stack([b, e, d], -1)[even]
    elif diagonals != "parallel":
        raise ValueError(f"grid: diagonals {diagonals!r}")
    if face_order == "halves":
        faces = np.concatenate([first, second])
    elif face_order == "cells":
        faces = np.stack([first, second], 1).reshape(-1, 3)
    else:
        raise ValueError(f"grid: face_order {face_order!r}")
    if up_normals:
        if height_field is not None:
            raise ValueError("grid: up_normals is for flat grids")
        normals = np.tile([0.0, 0.0, 1.0], (len(x), 1))
    else:
        normals = np.stack([-zx, -zy, np.ones_like(x)], -1)
        normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    tangent = np.stack([np.ones_like(x), np.zeros_like(x), zx], -1)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    return dict(positions=np.stack([x, y, z], -1), faces=faces, normals=normals,
                uv=np.stack([(x - x0) / (x1 - x0), y], -1), tangents=np.concatenate([tangent, np.ones((len(x), 1))], 1))


def arrays(mesh, names="positions faces uv"):
    """Some of a mesh dict's arrays as a tuple: ``positions, faces, uv = arrays(grid(2))``."""
    return tuple(mesh[name] for name in names.split())


def write_obj(path, positions, faces, uv=None):
    """A minimal OBJ writer for test inputs (1-based indices; ``uv`` shares the vertex indices)."""
    lines = [f"v {x:.17g} {y:.17g} {z:.17g}" for x, y, z in np.asarray(positions, float)]
    if uv is not None:
        lines += [f"vt {u:.17g} {v:.17g}" for u, v in np.asarray(uv, float)]
        lines += [f"f {a + 1}/{a + 1} {b + 1}/{b + 1} {c + 1}/{c + 1}" for a, b, c in faces]
    else:
        lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces]
    Path(path).write_text("\n".join(lines) + "\n")
    return Path(path)


# ----------------------------------------------------------------------------------------------
# height fields (f(x, y) -> h, dh/dx, dh/dy) and metrics

def sines(x, y, amplitude=0.02):
    """A smooth height field and its derivatives: h, dh/dx, dh/dy."""
    k1, k2 = 2 * np.pi * 2, 2 * np.pi * 3
    h = amplitude * (np.sin(k1 * x) * np.cos(k2 * y) + 0.5 * np.sin(k2 * x + 1.0))
    hx = amplitude * (k1 * np.cos(k1 * x) * np.cos(k2 * y) + 0.5 * k2 * np.cos(k2 * x + 1.0))
    hy = amplitude * (-k2 * np.sin(k1 * x) * np.sin(k2 * y))
    return h, hx, hy


def angles_deg(a, b):
    """Angles in degrees between the vectors of ``a`` and ``b`` (last axis; any lengths)."""
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b / np.linalg.norm(b, axis=-1, keepdims=True)
    return np.degrees(np.arccos(np.clip(np.sum(a * b, axis=-1), -1.0, 1.0)))


# ----------------------------------------------------------------------------------------------
# an independent glTF reader (pygltflib + numpy), so baker's own writer is not checked by itself

COMPONENTS = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16, 5125: np.uint32, 5126: np.float32}
WIDTH = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT4": 16}


def read_accessor(gltf, index):
    """Accessor ``index`` of a loaded GLB as an (count, width) array (no sparse support)."""
    accessor = gltf.accessors[index]
    view = gltf.bufferViews[accessor.bufferView]
    blob = gltf.binary_blob()
    dtype = np.dtype(COMPONENTS[accessor.componentType])
    width = WIDTH[accessor.type]
    start = (view.byteOffset or 0) + (accessor.byteOffset or 0)
    stride = view.byteStride or dtype.itemsize * width
    raw = np.frombuffer(blob, np.uint8, count=stride * (accessor.count - 1) + dtype.itemsize * width, offset=start)
    rows = np.lib.stride_tricks.as_strided(raw, (accessor.count, dtype.itemsize * width), (stride, 1))
    return np.ascontiguousarray(rows).view(dtype).reshape(accessor.count, width)


def read_primitive(path, mesh=0, primitive=0):
    """{attribute: array} plus 'indices' (F, 3) of one primitive of a GLB file, in the file's conventions."""
    import pygltflib

    gltf = pygltflib.GLTF2().load(str(path))
    prim = gltf.meshes[mesh].primitives[primitive]
    out = {name: read_accessor(gltf, index).astype(np.float64)
           for name, index in prim.attributes.__dict__.items() if index is not None}
    out["indices"] = read_accessor(gltf, prim.indices).reshape(-1, 3).astype(np.int64)
    return gltf, out


# ----------------------------------------------------------------------------------------------
# headless Chromium, driven over the DevTools protocol

CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--no-first-run", "--disable-background-networking",
                  "--disable-component-update", "--disable-sync", "--force-device-scale-factor=1",
                  # WebGL on the CPU: ANGLE over SwiftShader (no GPU on CI runners)
                  "--use-gl=angle", "--use-angle=swiftshader", "--enable-unsafe-swiftshader"]


class Chromium:
    """Headless Chromium driven over --remote-debugging-pipe (the DevTools protocol: JSON messages,
    each ended by a NUL byte, on the child's fd 3 (in) and fd 4 (out)); no websocket, no extra package.

    ``page(url, width, height)`` opens a tab and returns its session; ``send(method, session, **params)``
    a command's result; every event received is kept in ``events`` (``problems`` lists the console
    errors and warnings, uncaught exceptions and browser log errors among them).
    """

    def __init__(self, executable, profile):
        import os
        import subprocess

        child_in, self._to_child = os.pipe()
        self._from_child, child_out = os.pipe()

        def pipes_on_3_and_4():
            os.dup2(child_in, 3)
            os.dup2(child_out, 4)

        self.process = subprocess.Popen([executable, *CHROMIUM_FLAGS, "--remote-debugging-pipe",
                                         f"--user-data-dir={profile}", "about:blank"],
                                        preexec_fn=pipes_on_3_and_4, pass_fds=(3, 4),
                                        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        os.close(child_in)
        os.close(child_out)
        self._buffer, self._id, self.events = b"", 0, []

    def _receive(self, timeout):
        import json
        import os
        import select

        while b"\0" not in self._buffer:
            if not select.select([self._from_child], [], [], timeout)[0]:
                raise TimeoutError(f"chromium sent nothing for {timeout} s")
            chunk = os.read(self._from_child, 1 << 20)
            if not chunk:
                raise RuntimeError("chromium closed its DevTools pipe (did it start?)")
            self._buffer += chunk
        message, self._buffer = self._buffer.split(b"\0", 1)
        return json.loads(message)

    def send(self, method, session=None, *, timeout=120, **params):
        import json
        import os

        self._id += 1
        message = {"id": self._id, "method": method, "params": params}
        if session:
            message["sessionId"] = session
        os.write(self._to_child, json.dumps(message).encode() + b"\0")
        while True:
            reply = self._receive(timeout)
            if reply.get("id") == self._id:
                if "error" in reply:
                    raise RuntimeError(f"{method}: {reply['error']}")
                return reply["result"]
            self.events.append(reply)

    def wait_for(self, method, *, timeout=120):
        while True:
            for event in self.events:
                if event.get("method") == method:
                    self.events.remove(event)
                    return event
            self.events.append(self._receive(timeout))

    def page(self, url, width, height):
        target = self.send("Target.createTarget", url="about:blank")["targetId"]
        session = self.send("Target.attachToTarget", targetId=target, flatten=True)["sessionId"]
        for method in ("Runtime.enable", "Log.enable", "Page.enable"):
            self.send(method, session)
        self.send("Emulation.setDeviceMetricsOverride", session, width=width, height=height, deviceScaleFactor=1,
                  mobile=False)
        self.send("Page.navigate", session, url=url)
        self.wait_for("Page.loadEventFired")
        return session

    def evaluate(self, session, expression):
        """The value of a JavaScript expression (a promise is awaited); a thrown error raises."""
        result = self.send("Runtime.evaluate", session, expression=expression, awaitPromise=True, returnByValue=True)
        if "exceptionDetails" in result:
            details = result["exceptionDetails"]
            raise RuntimeError(details.get("exception", {}).get("description", details.get("text")))
        return result["result"].get("value")

    def screenshot(self, session, x, y, width, height):
        """(height, width, 3) float32 in [0, 1]: the page's pixels in that rectangle (CSS pixels, scale 1)."""
        import base64
        import tempfile

        from baker.io.images import read_image

        data = self.send("Page.captureScreenshot", session, format="png",
                         clip={"x": x, "y": y, "width": width, "height": height, "scale": 1},
                         captureBeyondViewport=True)["data"]
        with tempfile.NamedTemporaryFile(suffix=".png") as file:
            file.write(base64.b64decode(data))
            file.flush()
            return read_image(file.name)[..., :3]

    def problems(self):
        found = []
        for event in self.events:
            method, params = event.get("method"), event.get("params", {})
            if method == "Runtime.consoleAPICalled" and params["type"] in ("error", "warning", "assert"):
                found.append(f"console.{params['type']}: "
                             + " ".join(str(a.get("value", a.get("description"))) for a in params["args"]))
            elif method == "Runtime.exceptionThrown":
                details = params["exceptionDetails"]
                found.append(f"uncaught: {details.get('exception', {}).get('description', details['text'])}")
            elif method == "Log.entryAdded" and params["entry"]["level"] in ("error", "warning"):
                found.append(f"log {params['entry']['level']}: {params['entry']['text']} {params['entry'].get('url', '')}")
        return found

    def close(self):
        try:
            self.send("Browser.close", timeout=30)
        except (RuntimeError, TimeoutError, OSError):
            self.process.kill()
        self.process.wait(timeout=30)
