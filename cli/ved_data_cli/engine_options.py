"""The `--engine` options shared by `ingest` and `canonicalize` (docs/ray.md), and the engine they build."""

from __future__ import annotations

from typing import Optional

import typer

EngineOpt = typer.Option("local", "--engine", help="Where episodes run: 'local' (this machine, --jobs processes) or 'ray' (a Ray cluster; needs the ray extra).")
AddressOpt = typer.Option(None, "--address", help="--engine ray: the cluster to join ('auto' or HOST:PORT of `ray start --head`); default: start a local one.")
TaskCpusOpt = typer.Option(1.0, "--task-cpus", min=0.01, help="--engine ray: CPUs reserved per episode task (fractions pack tasks).")
TaskMemoryOpt = typer.Option(2.0, "--task-memory", min=0.0, help="--engine ray: memory reserved per task, GB.")
RetriesOpt = typer.Option(3, "--max-retries", min=0, help="--engine ray: retries of a task whose worker process died.")
ShardsOpt = typer.Option(0, "--export-shards", min=0, help="--engine ray: shards the export is cut into (0 = one per task slot).")


def build_engine(engine: str, jobs: int, address: Optional[str], task_cpus: float, task_memory: float,
                 max_retries: int, export_shards: int = 0):
    """The engine the options name (`jobs` is the local engine's; the Ray options are the Ray engine's)."""
    from ved_data.engines import LocalEngine, RayEngine

    if engine == "local":
        if address is not None:
            raise typer.BadParameter("needs --engine ray", param_hint="--address")
        return LocalEngine(jobs)
    if engine == "ray":
        from ved_data.engines.ray_cluster import import_ray

        import_ray()  # the install hint before any work
        return RayEngine(address=address, num_cpus=task_cpus, memory_gb=task_memory, max_retries=max_retries,
                         export_shards=export_shards)
    raise typer.BadParameter(f"must be 'local' or 'ray', got {engine!r}", param_hint="--engine")
