"""`ved-data diagnose`: the cue-conflict diagnostic (Embodiment-Following Rate per phase pair)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import typer
from rich import box
from rich.console import Console
from rich.table import Table

from ved_data.errors import VedError
from ved_data.workspace import DEFAULT_WORKSPACE

out = Console(soft_wrap=True)


def _parse_phase_pairs(text: Optional[str]) -> tuple[tuple[int, int], ...] | None:
    """'0>3,3>0' -> ((0, 3), (3, 0)); None -> every ordered pair."""
    if not text:
        return None
    pairs = []
    for part in text.split(","):
        i, sep, j = part.strip().partition(">")
        if not sep or not i.strip().isdigit() or not j.strip().isdigit():
            raise VedError(f"--phase-pairs: {part!r} is not 'i>j' with phase codes (0 approach .. 4 retreat)")
        pairs.append((int(i), int(j)))
    return tuple(pairs)


def register(app: typer.Typer) -> None:
    @app.command()
    def diagnose(
        dataset: str = typer.Argument(..., help="A dataset exported by ved-data: the path `canonicalize` printed or its repo id ORG/NAME."),
        policy: str = typer.Option(..., "--policy", "-p", help="module:function (obs dict -> absolute action) or a LeRobot pretrained policy folder."),
        pairs: int = typer.Option(20, "--pairs", "-n", help="Cue-conflict observations per phase pair (paper N = 20)."),
        seed: int = typer.Option(0, "--seed", help="Seed of the pair sampling."),
        phase_pairs: Optional[str] = typer.Option(None, "--phase-pairs", help="Ordered phase pairs 'i>j,...' (default: all)."),
        min_action_distance: float = typer.Option(0.05, "--min-action-distance", help="a_i and a_j must differ by at least this d, m."),
        lambda_r: float = typer.Option(0.06, "--lambda-r", help="Rotation weight of d, m/rad (paper 0.06)."),
        rgb: str = typer.Option("composite", "--rgb", help="RGB view in the observation: composite | keep | none."),
        repo_id: Optional[str] = typer.Option(None, "--repo-id", help="Dataset repo id (default: from meta/ved_data.json)."),
        output: Optional[Path] = typer.Option(None, "--output", "-o", help="Write the full report as JSON here (e.g. efr.json)."),
        workspace: Path = typer.Option(DEFAULT_WORKSPACE, "--workspace", "-w", help="Workspace to look a repo id up in."),
    ) -> None:
        """Build o(i→j) = scene of phase i + CER of phase j, run the policy, report EFR and the o_i / o_j sanity check."""
        from ved_data.api import resolve_dataset
        from ved_data.diagnose import DiagnosticConfig, run_diagnostic
        from ved_data.retarget.phases import Phase

        config = DiagnosticConfig(
            n_pairs=pairs, seed=seed, lambda_r=lambda_r, min_action_distance=min_action_distance,
            phase_pairs=_parse_phase_pairs(phase_pairs), rgb=rgb,
        )
        report = run_diagnostic(resolve_dataset(dataset, workspace), policy, config, repo_id=repo_id)
        table = Table(
            title=f"cue-conflict diagnostic · {policy}", box=box.SIMPLE_HEAD,
            caption="i: task phase, j: CER phase; ΔG, G_E, G_T: means (m); d|o_i, d|o_j: the unconflicted sanity check",
        )
        for column in ("i", "j", "N", "EFR", "ΔG", "G_E", "G_T", "d|o_i", "d|o_j"):
            table.add_column(column, justify="left" if column in ("i", "j") else "right", no_wrap=True)
        for row in report["pairs"]:
            table.add_row(
                Phase(row["phase_i"]).name.lower(), Phase(row["phase_j"]).name.lower(), str(row["n"]), f"{row['efr']:.2f}",
                f"{row['mean_delta_g']:+.3f}", f"{row['mean_g_e']:+.3f}", f"{row['mean_g_t']:+.3f}",
                f"{row['sanity_mean_d_task']:.3f}", f"{row['sanity_mean_d_embodiment']:.3f}",
            )
        out.print(table)
        out.print(f"EFR over all {sum(r['n'] for r in report['pairs'])} conflicts: {report['efr_overall']:.2f}"
                  + (f" · {len(report['skipped_pairs'])} phase pair(s) without distinct actions skipped" if report["skipped_pairs"] else ""))
        if output is not None:
            output.parent.mkdir(parents=True, exist_ok=True)
            output.write_text(json.dumps(report, indent=2))
            out.print(f"report: {output}")
