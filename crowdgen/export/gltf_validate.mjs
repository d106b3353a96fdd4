// Validate one glTF/GLB file with the Khronos glTF validator; print its JSON report.
// Usage: node gltf_validate.mjs <validator install folder> <asset path>
// The install folder holds node_modules/gltf-validator (npm install --prefix <folder>).
import { readFile } from "node:fs/promises";
import { createRequire } from "node:module";
import path from "node:path";

const [installDir, assetPath] = process.argv.slice(2);
if (!installDir || !assetPath) {
  console.error("usage: node gltf_validate.mjs <validator install folder> <asset path>");
  process.exit(2);
}
let validator;
try {
  validator = createRequire(path.join(path.resolve(installDir), "package.json"))("gltf-validator");
} catch (err) {
  console.error(`gltf-validator not found under ${installDir}: ${err.message}`);
  process.exit(3);
}
const asset = await readFile(assetPath);
const report = await validator.validateBytes(new Uint8Array(asset), {
  uri: path.basename(assetPath),
  maxIssues: 0,
  writeTimestamp: false,
  // resources outside a .glb are resolved beside it (for .gltf files)
  externalResourceFunction: (uri) =>
    readFile(path.resolve(path.dirname(assetPath), decodeURIComponent(uri))).then((b) => new Uint8Array(b)),
});
process.stdout.write(JSON.stringify(report));
