// Validates a .glb with the Khronos glTF-Validator and prints its report as JSON on stdout.
// Usage: node validate.mjs FILE.glb
import { readFileSync } from "node:fs";
import validator from "gltf-validator";

const file = process.argv[2];
const bytes = new Uint8Array(readFileSync(file));
const report = await validator.validateBytes(bytes, { uri: file, format: "glb", maxIssues: 0, writeTimestamp: false });
console.log(JSON.stringify(report));
