"""Several calibrated cameras in one capture, fused into the reference camera's frame.

A capture's top-level camera is the *reference* camera: landmarks, gripper frames, actions, the
CER and the canonical RGB view are all in its frame, exactly as for a one-camera capture. Extra
cameras (`capture.json` `cameras`, frames under `cameras/<name>/`) only add scene points:

- `pairing`: each reference frame takes each extra camera's frame nearest in time, within a
  tolerance (half a frame period by default); a reference frame without a partner in some
  camera uses the cameras it has (counted).
- `frames`, `ingest`: the per-camera frame tables ingest writes beside its own (frames checked from headers).
- `masks`: the embodiment mask of every extra camera, from the reference camera's landmarks and
  mask carried into that camera with the extrinsics.
- `fusion`: each camera's embodiment-free points moved into the reference frame, concatenated,
  cropped and voxelized once on the workspace-anchored grid.
- `provenance`: what the export records (reference camera, cameras fused, extrinsics).

The stages call into this package only when a capture has extra cameras, so one-camera captures
run exactly the code (and give exactly the bytes) they always did. Measured figures: docs/readers.md.
"""
