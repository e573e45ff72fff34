// Validates a .glb or .gltf with the Khronos glTF-Validator; prints its report as JSON.
import fs from 'node:fs';
import validator from 'gltf-validator';

const path = process.argv[2];
const bytes = new Uint8Array(fs.readFileSync(path));
const report = path.endsWith('.gltf')
  ? await validator.validateString(new TextDecoder().decode(bytes))
  : await validator.validateBytes(bytes);
process.stdout.write(JSON.stringify(report));
