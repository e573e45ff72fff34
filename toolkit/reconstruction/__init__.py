"""Reconstruction: 2D marker tracks of two cameras -> 3D markers -> head-aligned -> face-model
PC curves. Each stage is a plain function on arrays (no file I/O); ``pipeline`` chains them and
``toolkit reconstruct`` wires the pipeline to session and analysis files."""
