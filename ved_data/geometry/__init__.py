"""Pure geometry: arrays in, arrays out, frames in the names, shapes in the docstrings.

One module per concept: `camera` (intrinsics, deprojection, projection), `voxel` (workspace box,
voxel grid), `pointcloud` (RGB-D frame → scene cloud), `rotations`. Import from the modules
themselves; this package imports nothing so that importing one module stays cheap.
"""
