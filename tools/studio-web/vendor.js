// The parts of three.js crowdgen studio uses, bundled by scripts/setup.sh into
// crowdgen/studio/static/vendor/three-bundle.js (an ES module: the page works offline). Named
// imports only, so that the bundle leaves out what the page does not use (its parse is on the
// first view's path).
import {
  Box3, BoxGeometry, CapsuleGeometry, Color, DirectionalLight, Group, HemisphereLight, Mesh, MeshStandardMaterial,
  PerspectiveCamera, PlaneGeometry, Raycaster, SRGBColorSpace, Scene, Vector2, Vector3, WebGLRenderer,
} from "three";

export const THREE = {
  Box3, BoxGeometry, CapsuleGeometry, Color, DirectionalLight, Group, HemisphereLight, Mesh, MeshStandardMaterial,
  PerspectiveCamera, PlaneGeometry, Raycaster, SRGBColorSpace, Scene, Vector2, Vector3, WebGLRenderer,
};
export { OrbitControls } from "three/addons/controls/OrbitControls.js";
export { GLTFLoader } from "three/addons/loaders/GLTFLoader.js";
