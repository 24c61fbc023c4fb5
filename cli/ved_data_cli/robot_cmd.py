"""`ved-data robot-import`: teleoperated robot episodes (a LeRobot dataset with RGB-D and joints) as a ved-data dataset."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import typer
from rich.console import Console

out = Console(soft_wrap=True)


def register(app: typer.Typer) -> None:
    @app.command("robot-import")
    def robot_import(
        source: Path = typer.Argument(..., help="Root of a LeRobot dataset with colour, depth and the URDF's joint positions."),
        output: Path = typer.Option(..., "--output", "-o", help="Folder of the new ved-data dataset (new or empty)."),
        camera: Path = typer.Option(..., "--camera", help="JSON with the camera's width, height, fx, fy, cx, cy (capture.json's camera block)."),
        extrinsics: Optional[Path] = typer.Option(None, "--extrinsics", help="JSON 4x4 robot base pose in the camera (default: the recipe's robot.T_cam_base)."),
        task: str = typer.Option("pour_balls", "--task", help="Recipe (task name or .toml) whose settings the human data used."),
        variant: str = typer.Option("mask+cer", "--variant", help="mask+cer | mask | cer | vanilla"),
        camera_key: str = typer.Option("observation.images.cam", "--camera-key", help="The source's colour feature (depth: <key>_depth)."),
        joints_key: str = typer.Option("observation.state", "--joints-key", help="The source's joint-position feature (URDF order)."),
        repo_id: Optional[str] = typer.Option(None, "--repo-id", help="Repo id of the new dataset."),
        overrides: list[str] = typer.Option([], "--set", help="Recipe value, e.g. export.num_points=4096 (repeatable)."),
    ) -> None:
        """Remove the robot (rendered from its URDF), put the CER at its TCP, export with the human data's features."""
        import numpy as np

        from ved_data.api import apply_overrides
        from ved_data.capture import CameraModel
        from ved_data.recipe import load_recipe
        from ved_data.robot.episodes import RobotSource, import_robot_dataset

        recipe = apply_overrides(load_recipe(task), overrides)
        intrinsics = CameraModel.model_validate_json(camera.read_text()).intrinsics()
        T_cam_base = np.asarray(json.loads(extrinsics.read_text()), dtype=np.float64) if extrinsics else None
        summary = import_robot_dataset(RobotSource(source, camera_key=camera_key, joints_key=joints_key), output, recipe,
                                       intrinsics, T_cam_base, variant=variant, repo_id=repo_id)
        out.print(f"dataset: {output.resolve()}")
        out.print(f"repo_id: {summary['repo_id']} · episodes: {summary['episodes']} · frames: {summary['frames']} · fps: {summary['fps']}")
