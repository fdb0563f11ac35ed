/* baker's report viewer (baker/io/viewer.py): a job's GLB in three.js, from file:// without fetch().
 *
 * Each job's data comes from a classic script beside its outputs (<job>/viewer.js), added when its
 * viewer opens; it calls bakerViewer.register(name, {models, relief, environment}). The GLB bytes go
 * to THREE.GLTFLoader.parse, so the tangents and texture slots are read as a glTF client reads them.
 *
 * Shading: "lit" is the GLB's own material (three's MeshStandardMaterial; unlit for a light map)
 * under a turnable directional light and the run's environment as image-based lighting (an envmap
 * job's, else a neutral sky); "normals" is three's MeshNormalMaterial with the same normal map: the
 * shading normal in view space as (n + 1) / 2, which from baker's re-render cameras (a location hash
 * with view=..., see fixedView) is the object-space normal baker's verify re-renders.
 *
 * Relief (a job with a height or cone map): the maps' uv is offset where a view ray, entering at the
 * surface (depth 0 = the map's highest point), meets the depth field (bilinear, as the bake's cones
 * bound it): parallax occlusion (linear steps, then the crossing interpolated) or cone stepping
 * (conservative cones: cone steps; relaxed cones: relaxed steps, then a binary search), at most
 * `steps` lookups. The depth is the map's range in mesh units, turned into uv units by the mesh's
 * mesh_per_uv = sqrt(surface area / uv area).
 */
(function () {
  "use strict";
  const jobs = {};
  const scripts = {};
  let environmentSrc = null;
  let environmentData = null;
  const VIEWS = {  // baker.bakes.normal's re-render cameras: on the +direction side, looking along -direction
    px: [1, 0, 0], nx: [-1, 0, 0], py: [0, 1, 0], ny: [0, -1, 0], pz: [0, 0, 1], nz: [0, 0, -1],
  };

  function loadScript(src) {
    if (!scripts[src]) {
      scripts[src] = new Promise((resolve, reject) => {
        const script = document.createElement("script");
        script.src = src;
        script.onload = resolve;
        script.onerror = () => reject(new Error("cannot load " + src));
        document.head.appendChild(script);
      });
    }
    return scripts[src];
  }

  function bytes(text) {
    const binary = atob(text);
    const out = new Uint8Array(binary.length);
    for (let i = 0; i < binary.length; i++) out[i] = binary.charCodeAt(i);
    return out;
  }

  // ------------------------------------------------------------------------------------ relief shader
  const RELIEF_VERTEX = `
#ifndef USE_TANGENT
attribute vec4 tangent;
#endif
varying vec3 bakerT;
varying vec3 bakerB;
varying vec3 bakerN;
varying vec3 bakerView;
varying vec2 bakerUv;
`;
  const RELIEF_VERTEX_MAIN = `
  bakerN = normalize(normalMatrix * normal);
  bakerT = normalize((modelViewMatrix * vec4(tangent.xyz, 0.0)).xyz);
  bakerB = cross(bakerN, bakerT) * tangent.w;
  bakerView = -(modelViewMatrix * vec4(position, 1.0)).xyz;
  bakerUv = uv;
`;
  const RELIEF_FRAGMENT = `
uniform sampler2D bakerDepthMap;  // linear filter: the bilinear depth field
uniform sampler2D bakerConeMap;   // nearest filter: G = sqrt(cone ratio)
uniform int bakerReliefMode;      // 0 off, 1 parallax occlusion, 2 conservative cones, 3 relaxed cones
uniform int bakerSteps;
uniform float bakerDepthScale;    // uv units per unit of depth
uniform bool bakerDepthIsHeight;  // a height map (R = 1 - depth), else a cone map (R = depth)
varying vec3 bakerT;
varying vec3 bakerB;
varying vec3 bakerN;
varying vec3 bakerView;
varying vec2 bakerUv;
vec2 bakerOffset;
float bakerDepth(vec2 uv) {
  float r = texture2D(bakerDepthMap, uv).r;
  return bakerDepthIsHeight ? 1.0 - r : r;
}
vec2 bakerRelief() {
  if (bakerReliefMode == 0) return vec2(0.0);
  vec3 V = isOrthographic ? vec3(0.0, 0.0, 1.0) : normalize(bakerView);
  vec3 N = normalize(bakerN);
  vec3 T = normalize(bakerT - dot(bakerT, N) * N);
  vec3 B = normalize(bakerB);
  vec3 v = vec3(dot(V, T), dot(V, B), dot(V, N));
  // uv travel per unit of depth along the view ray; B runs along +v, which is -y in glTF's uv
  vec2 ds = -v.xy / max(v.z, 0.05) * bakerDepthScale * vec2(1.0, -1.0);
  float z = 0.0;
  if (bakerReliefMode == 1) {
    float dz = 1.0 / float(bakerSteps);
    float before = -bakerDepth(bakerUv);  // z - depth: < 0 above the surface
    for (int i = 0; i < 256; i++) {
      if (i >= bakerSteps) break;
      float gap = z + dz - bakerDepth(bakerUv + ds * (z + dz));
      if (gap >= 0.0) { z += dz * (-before) / max(gap - before, 1e-6); break; }
      z += dz;
      before = gap;
    }
  } else {
    float travel = length(ds);
    float last = 0.0;
    for (int i = 0; i < 256; i++) {
      if (i >= bakerSteps) break;
      vec2 p = bakerUv + ds * z;
      float depth = bakerDepth(p);
      if (z >= depth) break;
      float g = texture2D(bakerConeMap, p).g;
      float ratio = g * g;
      last = z;
      z += ratio * (depth - z) / (travel + ratio);
    }
    if (bakerReliefMode == 3) {  // relaxed: the last step may have crossed once; find the crossing
      float lo = last, hi = z;
      for (int k = 0; k < 8; k++) {
        float mid = 0.5 * (lo + hi);
        if (mid >= bakerDepth(bakerUv + ds * mid)) hi = mid; else lo = mid;
      }
      z = hi;
    }
  }
  return ds * min(z, 1.0);
}
#define vUv (vUv + bakerOffset)
#define vMapUv (vMapUv + bakerOffset)
#define vAoMapUv (vAoMapUv + bakerOffset)
#define vNormalMapUv (vNormalMapUv + bakerOffset)
#define vEmissiveMapUv (vEmissiveMapUv + bakerOffset)
#define vRoughnessMapUv (vRoughnessMapUv + bakerOffset)
#define vMetalnessMapUv (vMetalnessMapUv + bakerOffset)
`;

  function patchRelief(material, uniforms) {
    material.onBeforeCompile = (shader) => {
      Object.assign(shader.uniforms, uniforms);
      shader.vertexShader = RELIEF_VERTEX + shader.vertexShader.replace(/}\s*$/, RELIEF_VERTEX_MAIN + "}\n");
      shader.fragmentShader = shader.fragmentShader
        .replace("#include <uv_pars_fragment>", "#include <uv_pars_fragment>\n" + RELIEF_FRAGMENT)
        .replace(/void\s+main\s*\(\s*\)\s*{/, "void main() {\n  bakerOffset = bakerRelief();\n");
    };
    material.customProgramCacheKey = () => "baker-relief";
  }

  // ------------------------------------------------------------------------------------ textures
  function environmentTexture() {
    let width, height, data;
    if (environmentData) {
      ({ width, height } = environmentData);
      data = new Uint16Array(bytes(environmentData.rgba16f).buffer);
    } else {  // neutral: a soft sky over a darker ground, no direction singled out
      width = 64; height = 32;
      data = new Uint16Array(width * height * 4);
      for (let i = 0; i < height; i++) {
        const y = Math.sin(((i + 0.5) / height - 0.5) * Math.PI);  // row 0 the nadir (three's layout)
        const level = y > 0 ? 0.6 + 0.4 * y : 0.35 + 0.15 * (1 + y);
        for (let j = 0; j < width; j++) {
          for (let c = 0; c < 3; c++) data[4 * (i * width + j) + c] = THREE.DataUtils.toHalfFloat(level);
          data[4 * (i * width + j) + 3] = THREE.DataUtils.toHalfFloat(1);
        }
      }
    }
    const texture = new THREE.DataTexture(data, width, height, THREE.RGBAFormat, THREE.HalfFloatType);
    texture.mapping = THREE.EquirectangularReflectionMapping;
    texture.colorSpace = THREE.LinearSRGBColorSpace;
    texture.magFilter = texture.minFilter = THREE.LinearFilter;
    texture.needsUpdate = true;
    return texture;
  }

  async function imageTexture(base64, filter) {
    const bitmap = await createImageBitmap(new Blob([bytes(base64)], { type: "image/png" }),
      { colorSpaceConversion: "none", premultiplyAlpha: "none" });
    const texture = new THREE.Texture(bitmap);
    texture.flipY = false;  // as glTF textures: row 0 at uv y = 0
    texture.colorSpace = THREE.NoColorSpace;
    texture.magFilter = texture.minFilter = filter;
    texture.generateMipmaps = false;
    texture.needsUpdate = true;
    return texture;
  }

  function checkerTexture() {
    const canvas = document.createElement("canvas");
    canvas.width = canvas.height = 512;
    const g = canvas.getContext("2d");
    for (let i = 0; i < 8; i++) {
      for (let j = 0; j < 8; j++) {  // u to the right in red, v (glTF: down) in green, checks on top
        const dark = (i + j) % 2 ? 0.55 : 1.0;
        g.fillStyle = `rgb(${Math.round(255 * dark * (0.3 + 0.7 * j / 7))},${Math.round(255 * dark * (0.3 + 0.7 * i / 7))},${Math.round(200 * dark)})`;
        g.fillRect(64 * j, 64 * i, 64, 64);
      }
    }
    const texture = new THREE.CanvasTexture(canvas);
    texture.flipY = false;
    texture.colorSpace = THREE.SRGBColorSpace;
    texture.wrapS = texture.wrapT = THREE.RepeatWrapping;
    return texture;
  }

  function basisLines(geometry, length) {
    // T red, B = w N x T green, N blue, from every vertex
    const p = geometry.attributes.position, n = geometry.attributes.normal, t = geometry.attributes.tangent;
    const count = p.count, positions = new Float32Array(count * 18), colors = new Float32Array(count * 18);
    const P = new THREE.Vector3(), N = new THREE.Vector3(), T = new THREE.Vector3(), B = new THREE.Vector3();
    const axes = [T, B, N], rgb = [[1, 0.1, 0.1], [0.1, 1, 0.1], [0.2, 0.4, 1]];
    for (let i = 0; i < count; i++) {
      P.fromBufferAttribute(p, i); N.fromBufferAttribute(n, i); T.set(t.getX(i), t.getY(i), t.getZ(i));
      B.crossVectors(N, T).multiplyScalar(t.getW(i));
      for (let a = 0; a < 3; a++) {
        const o = 18 * i + 6 * a, end = axes[a].clone().multiplyScalar(length).add(P);
        positions.set([P.x, P.y, P.z, end.x, end.y, end.z], o);
        colors.set([...rgb[a], ...rgb[a]], o);
      }
    }
    const lines = new THREE.BufferGeometry();
    lines.setAttribute("position", new THREE.BufferAttribute(positions, 3));
    lines.setAttribute("color", new THREE.BufferAttribute(colors, 3));
    return new THREE.LineSegments(lines, new THREE.LineBasicMaterial({ vertexColors: true }));
  }

  // ------------------------------------------------------------------------------------ the viewer
  class Viewer {
    constructor(container, name, data, options) {
      this.container = container;
      this.data = data;
      this.options = options;
      this.state = { shading: options.shading || "lit", normalMap: options.normalmap !== "0", ao: true,
                     tbn: false, checker: false, wireframe: false, background: true,
                     relief: 0, steps: 32, depth: 1, azimuth: 45, elevation: 40, light: 1, exposure: 0.5 };
      this.ready = this.build(name);
    }

    async build(name) {
      const fixed = !!this.options.view;
      const size = Number(this.options.size) || 0;
      const width = size || Math.min(this.container.clientWidth || 720, 960), height = size || Math.round(width * 0.6);
      const renderer = this.renderer = new THREE.WebGLRenderer({ antialias: !fixed, preserveDrawingBuffer: true });
      renderer.setPixelRatio(fixed ? 1 : window.devicePixelRatio);
      renderer.setSize(width, height);
      renderer.toneMapping = THREE.ACESFilmicToneMapping;
      this.scene = new THREE.Scene();
      this.envTexture = environmentTexture();
      this.scene.environment = this.envTexture;

      // the models, as GLTFLoader reads them
      const loader = new THREE.GLTFLoader();
      this.meshes = [];
      for (const model of this.data.models || []) {
        const glb = bytes(model.glb);
        const gltf = await loader.parseAsync(glb.buffer, "");
        gltf.scene.traverse((object) => { if (object.isMesh) this.meshes.push(object); });
        this.scene.add(gltf.scene);
      }
      const box = new THREE.Box3().setFromObject(this.scene);
      const center = box.getCenter(new THREE.Vector3()), radius = Math.max(box.getSize(new THREE.Vector3()).length() / 2, 1e-6);
      this.center = center; this.radius = radius;

      // the relief maps (one image: a cone map's R and G, or a height map's grey)
      const relief = this.data.relief;
      this.reliefUniforms = {
        bakerDepthMap: { value: null }, bakerConeMap: { value: null }, bakerReliefMode: { value: 0 },
        bakerSteps: { value: 32 }, bakerDepthScale: { value: 0 }, bakerDepthIsHeight: { value: false },
      };
      if (relief) {
        this.reliefUniforms.bakerDepthMap.value = await imageTexture(relief.png, THREE.LinearFilter);
        this.reliefUniforms.bakerConeMap.value = await imageTexture(relief.png, THREE.NearestFilter);
        this.reliefUniforms.bakerDepthIsHeight.value = relief.kind === "height";
      }
      this.checker = checkerTexture();
      for (const mesh of this.meshes) {
        const lit = mesh.material;
        mesh.userData.baker = {
          lit, map: lit.map, normalMap: lit.normalMap || null, aoMap: lit.aoMap || null,
          normals: new THREE.MeshNormalMaterial({ normalMap: lit.normalMap || null, side: lit.side }),
        };
        if (lit.normalScale) mesh.userData.baker.normals.normalScale.copy(lit.normalScale);
        if (relief && mesh.geometry.attributes.tangent) {
          patchRelief(lit, this.reliefUniforms);
          patchRelief(mesh.userData.baker.normals, this.reliefUniforms);
        }
        const wire = new THREE.LineSegments(new THREE.WireframeGeometry(mesh.geometry),
          new THREE.LineBasicMaterial({ color: 0x000000, transparent: true, opacity: 0.35 }));
        mesh.add(wire);
        mesh.userData.baker.wire = wire;
        if (mesh.geometry.attributes.tangent) {
          const basis = basisLines(mesh.geometry, 0.02 * radius);
          mesh.add(basis);
          mesh.userData.baker.basis = basis;
        }
      }

      // light and camera
      this.light = new THREE.DirectionalLight(0xffffff, 2);
      this.scene.add(this.light, this.light.target);
      this.light.target.position.copy(center);
      if (fixed) {
        const direction = new THREE.Vector3(...VIEWS[this.options.view]);
        const c = this.options.center ? new THREE.Vector3(...this.options.center.split(",").map(Number)) : center;
        const r = Number(this.options.radius) || radius;
        this.camera = new THREE.OrthographicCamera(-r, r, r, -r, 0.01 * r, 4 * r);
        this.camera.up.set(...(Math.abs(direction.y) === 1 ? [0, 0, -1] : [0, 1, 0]));
        this.camera.position.copy(c).addScaledVector(direction, 2 * r);
        this.camera.lookAt(c);
        this.camera.updateMatrixWorld();
        this.state.background = false;
      } else {
        this.camera = new THREE.PerspectiveCamera(40, width / height, 0.01 * radius, 100 * radius);
        this.camera.position.copy(center).add(new THREE.Vector3(0.6, 0.4, 1).normalize().multiplyScalar(2.8 * radius));
        this.controls = new THREE.OrbitControls(this.camera, renderer.domElement);
        this.controls.target.copy(center);
        this.controls.update();
        this.controls.addEventListener("change", () => this.render());
      }

      this.container.innerHTML = "";
      if (!fixed) this.container.appendChild(this.panel(name));
      else {  // the canvas alone at the page's top-left corner, its pixels unscaled: a screenshot's clip
        Object.assign(renderer.domElement.style, { border: "0", position: "fixed", left: "0", top: "0", zIndex: "10" });
      }
      this.container.appendChild(renderer.domElement);
      this.apply();
      return this;
    }

    panel(name) {
      const panel = document.createElement("div");
      panel.className = "baker-viewer-panel";
      const add = (label, input) => {
        const span = document.createElement("label");
        span.append(input, " " + label);
        panel.append(span, " ");
        return input;
      };
      const check = (label, key, enabled = true) => {
        const input = document.createElement("input");
        input.type = "checkbox"; input.checked = this.state[key]; input.disabled = !enabled;
        input.dataset.key = key;
        input.onchange = () => { this.state[key] = input.checked; this.apply(); };
        return add(label, input);
      };
      const choice = (label, key, items) => {
        const select = document.createElement("select");
        select.dataset.key = key;
        for (const [value, text] of items) select.add(new Option(text, value));
        select.value = this.state[key];
        select.onchange = () => { this.state[key] = isNaN(select.value) ? select.value : Number(select.value); this.apply(); };
        return add(label, select);
      };
      const range = (label, key, min, max, step) => {
        const input = document.createElement("input");
        Object.assign(input, { type: "range", min, max, step, value: this.state[key] });
        input.dataset.key = key;
        input.oninput = () => { this.state[key] = Number(input.value); this.apply(); };
        return add(label, input);
      };
      const has = (slot) => this.meshes.some((m) => m.userData.baker[slot]);
      choice("shading", "shading", [["lit", "lit"], ["normals", "normals (view space)"]]);
      check("normal map", "normalMap", has("normalMap"));
      check("AO", "ao", has("aoMap"));
      check("T/B/N", "tbn", has("basis"));
      check("UV checker", "checker");
      check("wireframe", "wireframe");
      check("environment", "background");
      panel.append(document.createElement("br"));
      const relief = this.data.relief;
      const methods = [[0, "off"]];
      if (relief) methods.push([1, "parallax occlusion"]);
      if (relief && relief.kind === "cone") methods.push([relief.cone === "relaxed" ? 3 : 2, `cone stepping (${relief.cone})`]);
      choice("relief", "relief", methods).disabled = !relief;
      range("steps", "steps", 1, 128, 1);
      range("depth x", "depth", 0, 4, 0.05);
      range("light azimuth", "azimuth", 0, 360, 1);
      range("elevation", "elevation", -90, 90, 1);
      range("intensity", "light", 0, 8, 0.1);
      range("exposure", "exposure", 0.05, 4, 0.05);
      return panel;
    }

    apply() {
      const s = this.state;
      for (const mesh of this.meshes) {
        const b = mesh.userData.baker;
        const material = s.shading === "normals" ? b.normals : b.lit;
        const set = (key, value) => {
          if (key in material && material[key] !== value) { material[key] = value; material.needsUpdate = true; }
        };
        set("normalMap", s.normalMap ? b.normalMap : null);
        if (material === b.lit) {
          set("aoMap", s.ao ? b.aoMap : null);
          set("map", s.checker ? this.checker : b.map);
        }
        mesh.material = material;
        b.wire.visible = s.wireframe;
        if (b.basis) b.basis.visible = s.tbn;
      }
      const relief = this.data.relief;
      if (relief) {
        const u = this.reliefUniforms;
        u.bakerReliefMode.value = s.relief;
        u.bakerSteps.value = s.steps;
        u.bakerDepthScale.value = s.depth * relief.depth / relief.mesh_per_uv;
      }
      const azimuth = THREE.MathUtils.degToRad(s.azimuth), elevation = THREE.MathUtils.degToRad(s.elevation);
      this.light.position.copy(this.center).add(new THREE.Vector3(Math.cos(elevation) * Math.sin(azimuth),
        Math.sin(elevation), Math.cos(elevation) * Math.cos(azimuth)).multiplyScalar(4 * this.radius));
      this.light.intensity = s.light;
      this.renderer.toneMappingExposure = s.exposure;
      this.scene.background = s.background && s.shading === "lit" ? this.envTexture : new THREE.Color(0x000000);
      this.render();
    }

    render() {
      this.renderer.render(this.scene, this.camera);
    }
  }

  // ------------------------------------------------------------------------------------ the page
  const viewers = {};

  async function open(name, options = {}) {
    const container = document.querySelector(`.baker-viewer[data-job="${CSS.escape(name)}"]`);
    if (!container) throw new Error(`no 3D viewer for job ${name} in this report`);
    if (!viewers[name]) {
      viewers[name] = (async () => {
        container.textContent = "loading...";
        try {
          await loadScript(container.dataset.src);
          if (environmentSrc) await loadScript(environmentSrc);
          return await new Viewer(container, name, jobs[name], options).ready;
        } catch (error) {
          container.textContent = `3D viewer: ${error.message || error}`;
          console.error(error);
          throw error;
        }
      })();
    }
    return viewers[name];
  }

  // #view=JOB opens that job's viewer; with camera=px|nx|py|ny|pz|nz (and center=x,y,z, radius=r,
  // size=pixels) it looks from baker's re-render camera; shading=normals, normalmap=0 set the toggles.
  function fromHash() {
    const params = new URLSearchParams(location.hash.slice(1));
    if (!params.get("view")) return Promise.resolve(null);
    const options = Object.fromEntries(params);
    if (options.camera) options.view = options.camera; else delete options.view;
    const viewer = open(params.get("view"), options);
    if (!options.view) viewer.then((v) => v.container.scrollIntoView());
    return viewer.then(() => new Promise((resolve) => requestAnimationFrame(() => resolve(true))));
  }

  window.bakerViewer = {
    register(name, data) {
      jobs[name] = data;
      if (data.environment) environmentData = data.environment;
    },
    init(options) {
      environmentSrc = options.environment || null;
      window.bakerViewer.ready = fromHash();
    },
    open,
  };
})();
