// Reads a .glb with three.js's GLTFLoader and prints what it found as JSON on stdout: the base
// positions, each morph target's position deltas, the target names and the first animation's
// weight track (times, values). Used by tests/toolkit/test_face_animation.py.
import fs from 'node:fs';
import { GLTFLoader } from 'three/examples/jsm/loaders/GLTFLoader.js';

const buf = fs.readFileSync(process.argv[2]);
const data = buf.buffer.slice(buf.byteOffset, buf.byteOffset + buf.byteLength);
new GLTFLoader().parse(data, '', (gltf) => {
  let mesh = null;
  gltf.scene.traverse((o) => { if (o.isMesh) mesh = o; });
  const geo = mesh.geometry;
  const track = gltf.animations[0].tracks[0];
  process.stdout.write(JSON.stringify({
    position: Array.from(geo.attributes.position.array),
    targets: geo.morphAttributes.position.map((a) => Array.from(a.array)),
    relative: geo.morphTargetsRelative,
    index: Array.from(geo.index.array),
    names: mesh.morphTargetDictionary,
    track: track.name,
    times: Array.from(track.times),
    values: Array.from(track.values),
  }));
}, (err) => { console.error(String(err)); process.exit(1); });
