"""`ved-data push DATASET --repo-id ORG/NAME`: publish an exported dataset to the Hugging Face hub."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer
from rich.console import Console

from ved_data.push import DEFAULT_LICENSE
from ved_data.workspace import DEFAULT_WORKSPACE

out = Console(soft_wrap=True)


def push(
    dataset: str = typer.Argument(..., help="The dataset `ved-data canonicalize` printed (<workspace>/lerobot/<repo_id>, its --output copy) or its repo id."),
    repo_id: str = typer.Option(..., "--repo-id", help="Hub dataset repo to push to: ORG/NAME."),
    private: bool = typer.Option(False, "--private", help="Create the repo private."),
    tags: Optional[list[str]] = typer.Option(None, "--tags", help="Extra card tags (repeatable)."),
    license: str = typer.Option(DEFAULT_LICENSE, "--license", help="Licence identifier for the card."),
    branch: Optional[str] = typer.Option(None, "--branch", help="Push to this branch (created if missing)."),
    force: bool = typer.Option(False, "--force", help="Push even if the repo already exists (adds a commit)."),
    workspace: Path = typer.Option(DEFAULT_WORKSPACE, "--workspace", "-w", help="Workspace to look a repo id up in."),
) -> None:
    """Upload the dataset with lerobot, with a card saying how ved-data made it."""
    from ved_data.api import resolve_dataset
    from ved_data.push import push_dataset

    result = push_dataset(resolve_dataset(dataset, workspace), repo_id, private=private, tags=tags or (), license=license, branch=branch, force=force)
    out.print(f"pushed {len(result.files)} file(s) to {result.url}" + (" (private)" if result.private else ""))


def register(app: typer.Typer) -> None:
    app.command("push")(push)
