"""The face model driven by PC curves, as a glTF 2.0 mesh animation (written by pygltflib).

One mesh, one morph target per PC, one animation of the morph weights:

- the base mesh is the PCA mean of the face model's poses; target ``pc<k>`` moves every vertex
  by one standard deviation of PC k over the model's poses, so a weight is the PC coefficient
  in standard deviations (``pcs[:, k] / pc_sdev[k]``, mostly within ±3) and the mesh at any
  instant is the face model's PCA reconstruction of the curves;
- glTF's axes and units: metres, +Y up, +Z the way the face looks, +X the speaker's left
  (the face model's head frame, mm / 1000);
- the animation samples the weights at the given instants (LINEAR), times from 0 s; the
  target names are in ``mesh.extras.targetNames`` (read by Blender and three.js).

``.glb`` writes one binary file; ``.gltf`` a JSON file with the buffer embedded (base64).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from visemecap.errors import InputError
from visemecap.face_model import FaceModel

SUFFIXES = (".glb", ".gltf")


def _accessor(gltf, blob: bytearray, data: np.ndarray, kind: str, target: int | None, minmax: bool):
    """Append ``data`` to the binary blob with its bufferView and accessor; index returned."""
    import pygltflib

    ctype = {
        np.dtype(np.float32): pygltflib.FLOAT,
        np.dtype(np.uint32): pygltflib.UNSIGNED_INT,
    }[data.dtype]
    while len(blob) % 4:  # every view 4-byte aligned
        blob.append(0)
    view = pygltflib.BufferView(
        buffer=0, byteOffset=len(blob), byteLength=data.nbytes, target=target
    )
    blob.extend(data.tobytes())
    gltf.bufferViews.append(view)
    flat = data.reshape(len(data), -1)
    acc = pygltflib.Accessor(
        bufferView=len(gltf.bufferViews) - 1,
        componentType=ctype,
        count=len(data) if kind != "SCALAR" or data.ndim == 1 else data.size,
        type=kind,
        max=flat.max(axis=0).tolist() if minmax else None,
        min=flat.min(axis=0).tolist() if minmax else None,
    )
    gltf.accessors.append(acc)
    return len(gltf.accessors) - 1


def morph_weights(model: FaceModel, pcs: np.ndarray) -> np.ndarray:
    """(n, 7) PC coefficients (mm) -> (n, 7) morph weights (standard deviations)."""
    return np.asarray(pcs, float) / model.pc_sdev


def write_face_gltf(
    path: Path | str,
    model: FaceModel,
    times_s: np.ndarray,
    pcs: np.ndarray,
    name: str = "face",
    binary: bool | None = None,
) -> Path:
    """Write the face model animated by ``pcs`` to a glTF 2.0 file.

    Parameters
    ----------
    path : ``.glb`` (binary) or ``.gltf`` (JSON, buffer embedded).
    times_s : (n,) increasing instants, s (the animation starts at the first).
    pcs : (n, 7) PC coefficients of the face model, mm; NaN rows are left out.
    name : the mesh, node and animation name.
    binary : GLB (True) or JSON glTF (False); None: from ``path``'s suffix.
    """
    import pygltflib

    path = Path(path)
    if binary is None:
        if path.suffix.lower() not in SUFFIXES:
            raise InputError(f"{path}: a glTF file ends in .glb (binary) or .gltf (JSON)")
        binary = path.suffix.lower() == ".glb"
    t = np.asarray(times_s, float)
    w = morph_weights(model, pcs)
    ok = np.isfinite(t) & np.isfinite(w).all(axis=1)
    if not ok.any():
        raise InputError(f"{name}: no finite PC samples to animate")
    t, w = t[ok] - t[ok][0], w[ok]
    n_pcs = w.shape[1]
    base = (model.pc_mean.reshape(-1, 3) / 1000.0).astype(np.float32)
    deltas = (
        (np.sqrt(model.n_vertices) * model.pcs * model.pc_sdev[:, None]).reshape(n_pcs, -1, 3)
        / 1000.0
    ).astype(np.float32)

    gltf = pygltflib.GLTF2(asset=pygltflib.Asset(version="2.0", generator="visemecap"))
    blob = bytearray()
    pos = _accessor(gltf, blob, base, "VEC3", pygltflib.ARRAY_BUFFER, True)
    targets = [
        {"POSITION": _accessor(gltf, blob, d, "VEC3", pygltflib.ARRAY_BUFFER, True)} for d in deltas
    ]
    tris = _accessor(
        gltf,
        blob,
        np.asarray(model.triangles, np.uint32).reshape(-1),
        "SCALAR",
        pygltflib.ELEMENT_ARRAY_BUFFER,
        False,
    )
    times = _accessor(gltf, blob, t.astype(np.float32), "SCALAR", None, True)
    weights = _accessor(gltf, blob, w.astype(np.float32).reshape(-1), "SCALAR", None, False)
    names = [f"pc{k + 1}" for k in range(n_pcs)]
    gltf.meshes.append(
        pygltflib.Mesh(
            name=name,
            primitives=[
                pygltflib.Primitive(
                    attributes=pygltflib.Attributes(POSITION=pos),
                    indices=tris,
                    targets=targets,
                    mode=pygltflib.TRIANGLES,
                )
            ],
            weights=[float(x) for x in w[0]],
            extras={"targetNames": names},
        )
    )
    gltf.nodes.append(pygltflib.Node(name=name, mesh=0))
    gltf.scenes.append(pygltflib.Scene(nodes=[0]))
    gltf.scene = 0
    gltf.animations.append(
        pygltflib.Animation(
            name=name,
            samplers=[
                pygltflib.AnimationSampler(input=times, output=weights, interpolation="LINEAR")
            ],
            channels=[
                pygltflib.AnimationChannel(
                    sampler=0, target=pygltflib.AnimationChannelTarget(node=0, path="weights")
                )
            ],
        )
    )
    gltf.buffers.append(pygltflib.Buffer(byteLength=len(blob)))
    gltf.set_binary_blob(bytes(blob))
    if binary:
        gltf.save_binary(str(path))
    else:
        gltf.convert_buffers(pygltflib.BufferFormat.DATAURI)
        gltf.save_json(str(path))
    return path
