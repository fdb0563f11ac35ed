// What baker's report viewer (baker/io/viewer_assets/viewer.js) uses of three.js, as one global THREE.
export {
  ACESFilmicToneMapping, Box3, BufferAttribute, BufferGeometry, CanvasTexture, Color, DataTexture, DataUtils,
  DirectionalLight, EquirectangularReflectionMapping, HalfFloatType, LinearFilter, LinearSRGBColorSpace,
  LineBasicMaterial, LineSegments, MathUtils, MeshNormalMaterial, NearestFilter, NoColorSpace, OrthographicCamera,
  PerspectiveCamera, RepeatWrapping, RGBAFormat, Scene, SRGBColorSpace, Texture, Vector3, WebGLRenderer,
  WireframeGeometry, REVISION,
} from "three";
export { GLTFLoader } from "three/addons/loaders/GLTFLoader.js";
export { OrbitControls } from "three/addons/controls/OrbitControls.js";
