// The parts of three.js crowdgen studio uses, bundled by scripts/setup.sh into
// crowdgen/studio/static/vendor/three-bundle.js (an ES module: the page works offline).
export * as THREE from "three";
export { OrbitControls } from "three/addons/controls/OrbitControls.js";
export { GLTFLoader } from "three/addons/loaders/GLTFLoader.js";
