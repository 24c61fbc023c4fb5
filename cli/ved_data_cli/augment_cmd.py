"""`ved-data augment`: write configuration-decorrelation augmented variants as a new LeRobot dataset."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer
from rich.console import Console

from ved_data.workspace import DEFAULT_WORKSPACE

out = Console(soft_wrap=True)


def register(app: typer.Typer) -> None:
    @app.command()
    def augment(
        dataset: str = typer.Argument(..., help="A dataset exported by ved-data: the path `canonicalize` printed or its repo id ORG/NAME."),
        copies: int = typer.Option(1, "--copies", "-k", help="Augmented variants per recovery-eligible frame."),
        output: Path = typer.Option(..., "--output", "-o", help="Folder of the new dataset."),
        seed: int = typer.Option(0, "--seed", help="Base seed (the same seed writes the same dataset)."),
        max_rotation_deg: float = typer.Option(60.0, "--max-rotation-deg", help="Largest perturbation angle (paper 60°)."),
        max_translation: float = typer.Option(0.10, "--max-translation", help="Radius of the position perturbation, m."),
        v_max: float = typer.Option(0.02, "--v-max", help="Recovery speed cap, m/step (paper 0.02)."),
        omega_max: float = typer.Option(0.15, "--omega-max", help="Recovery angular cap, rad/step (paper 0.15)."),
        collision_distance: float = typer.Option(0.01, "--collision-distance", help="CER-to-scene distance below which a pose collides, m."),
        max_tries: int = typer.Option(10, "--max-tries", help="Perturbations tried per variant before giving up."),
        chunk: int = typer.Option(20, "--chunk", help="Action chunk length the variants are laid out for."),
        max_variants: Optional[int] = typer.Option(None, "--max-variants-per-episode", help="At most this many eligible frames per episode get variants."),
        rgb: str = typer.Option("composite", "--rgb", help="composite (move the CER in the RGB view) | keep (leave the view)."),
        repo_id: Optional[str] = typer.Option(None, "--repo-id", help="Repo id of the new dataset (default <source>_aug<K>)."),
        overwrite: bool = typer.Option(False, "--overwrite", help="Replace --output if it exists."),
        workspace: Path = typer.Option(DEFAULT_WORKSPACE, "--workspace", "-w", help="Workspace to look a repo id up in."),
    ) -> None:
        """Original episodes plus K augmented variants per eligible frame (layout: ved_data/augment/materialize.py)."""
        from ved_data.augment.config import AugmentConfig
        from ved_data.api import resolve_dataset
        from ved_data.augment.materialize import materialize_augmented

        config = AugmentConfig(
            max_rotation_deg=max_rotation_deg, max_translation_m=max_translation, v_max=v_max, omega_max=omega_max,
            collision_distance_m=collision_distance, max_tries=max_tries, chunk_size=chunk,
        )
        summary = materialize_augmented(
            resolve_dataset(dataset, workspace), output, copies, seed=seed, config=config, output_repo_id=repo_id,
            max_variants_per_episode=max_variants, rgb=rgb, overwrite=overwrite,
        )
        out.print(f"dataset: {summary.path}")
        out.print(f"repo_id: {summary.repo_id} · episodes: {summary.episodes} ({summary.source_episodes} source + "
                  f"{summary.variant_episodes} variants) · frames: {summary.frames} · gave up: {summary.gave_up}")
