"""The viewer layout: the camera image with its overlays beside the 3D scene, plots underneath.

Left: the RGB image with mask, landmarks and skeleton on top (the depth and the canonical view in
smaller panels below). Right: the 3D scene (clouds, hand, gripper frame, trajectories, action
chunk, workspace box) over the phase / recovery and width plots and the event log. The depth
image is left out of the 3D view: the viewer would back-project it into a second, unmasked
cloud on top of the scene cloud.
"""

from __future__ import annotations

import rerun.blueprint as rrb

from ved_data.view import entities as E

IMAGE_OVERLAYS_SHARE = 3
SMALL_PANELS_SHARE = 2
SCENE_SHARE = 3
PLOTS_SHARE = 1
LEFT_COLUMN_SHARE = 2
RIGHT_COLUMN_SHARE = 3
# Initial 3D eye: above and behind the camera (camera frame, y down), looking into the workspace.
EYE_POSITION_M = (0.6, -0.8, -0.45)
EYE_TARGET_M = (0.0, 0.0, 0.8)
EYE_UP = (0.0, -1.0, 0.0)


def _scene_and_plots() -> rrb.Vertical:
    return rrb.Vertical(
        rrb.Spatial3DView(
            origin=E.WORLD,
            contents=["$origin/**", f"- {E.DEPTH}"],
            name="scene (camera frame)",
            eye_controls=rrb.EyeControls3D(position=EYE_POSITION_M, look_target=EYE_TARGET_M, eye_up=EYE_UP),
        ),
        rrb.Horizontal(
            rrb.TimeSeriesView(origin=E.PLOTS, contents=[E.PHASE_PLOT, E.RECOVERY_PLOT], name="phase · recovery eligible"),
            rrb.TimeSeriesView(origin=E.WIDTH_PLOTS, name="gripper width (m)"),
            rrb.TextLogView(origin="log", name="events"),
        ),
        row_shares=[SCENE_SHARE, PLOTS_SHARE],
    )


def _camera_view(name: str) -> rrb.Spatial2DView:
    return rrb.Spatial2DView(origin=E.CAMERA, contents=["$origin/**", f"- {E.DEPTH}"], name=name)


def episode_blueprint() -> rrb.Blueprint:
    """Layout for a workspace episode (all stages)."""
    left = rrb.Vertical(
        _camera_view("camera: RGB · mask · landmarks"),
        rrb.Horizontal(
            rrb.Spatial2DView(origin=E.CAMERA, contents=[E.DEPTH], name="depth"),
            rrb.Spatial2DView(origin=E.CANONICAL_VIEW, name="canonical view"),
        ),
        row_shares=[IMAGE_OVERLAYS_SHARE, SMALL_PANELS_SHARE],
    )
    return rrb.Blueprint(
        rrb.Horizontal(left, _scene_and_plots(), column_shares=[LEFT_COLUMN_SHARE, RIGHT_COLUMN_SHARE]),
        rrb.TimePanel(timeline=E.FRAME_TIMELINE, state="collapsed"),
        collapse_panels=True,
    )


def dataset_blueprint() -> rrb.Blueprint:
    """Layout for an exported LeRobot dataset episode (its image, cloud, CER, action, phase)."""
    return rrb.Blueprint(
        rrb.Horizontal(_camera_view("dataset image"), _scene_and_plots(), column_shares=[LEFT_COLUMN_SHARE, RIGHT_COLUMN_SHARE]),
        rrb.TimePanel(timeline=E.FRAME_TIMELINE, state="collapsed"),
        collapse_panels=True,
    )
