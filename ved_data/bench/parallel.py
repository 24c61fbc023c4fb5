"""`ved-data bench jobs`: wall time and peak memory of `ved-data ingest --jobs N` on generated episodes.

Each configuration runs as a real `ved-data ingest` process into its own workspace; the resident
memory of the whole process tree (the command and its workers; with `--engine ray` also the local
cluster it starts: GCS, raylet, workers) is sampled while it runs. The artifacts of every
configuration are compared byte for byte with each other.

With `--engine ray` (docs/ray.md) the same episodes also run through `ingest --engine ray`, then a
simulated weak-scaling series: `episodes_per_worker` episodes per Ray worker process over 1, 2, 4
workers on this machine's cores (each task reserving cores/W CPUs, so W run at once), and the fixed
costs by name (cluster start, start-up check, a cold worker's first task, a warm round trip).
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Sequence

import psutil

from ved_data.bench.synthetic import generate_benchmark_episodes

SAMPLE_INTERVAL_S = 0.2


def _tree_rss(process: psutil.Process) -> int:
    total = 0
    for proc in [process, *process.children(recursive=True)]:
        try:
            total += proc.memory_info().rss
        except psutil.Error:
            pass
    return total


def run_measured(command: Sequence[str]) -> tuple[float, int, int]:
    """(wall seconds, peak tree RSS bytes, return code) of a command."""
    start = time.perf_counter()
    child = subprocess.Popen(list(command), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    watched = psutil.Process(child.pid)
    peak = 0
    while child.poll() is None:
        peak = max(peak, _tree_rss(watched))
        time.sleep(SAMPLE_INTERVAL_S)
    return time.perf_counter() - start, peak, child.returncode


def artifact_digest(workspace: Path) -> str:
    """One hash over every artifact file (manifests excluded: they hold wall-clock seconds)."""
    digest = hashlib.sha256()
    episodes = workspace / "episodes"
    for path in sorted(episodes.rglob("*")):
        if path.is_file() and path.name != "manifest.json":
            digest.update(str(path.relative_to(episodes)).encode())
            digest.update(path.read_bytes())
    return digest.hexdigest()


def bench_jobs(episodes: int = 20, frames: int = 12, jobs: Sequence[int] = (1, 2), seed: int = 0,
               raw: Path | None = None, workdir: Path | None = None, engines: Sequence[str] = ("local",),
               scaling_workers: Sequence[int] = (1, 2, 4), episodes_per_worker: int = 8) -> dict[str, Any]:
    cli = str(Path(sys.executable).with_name("ved-data"))
    figures: dict[str, Any] = {}
    with tempfile.TemporaryDirectory(dir=workdir) as tmp:
        root = Path(tmp)
        if raw is None:
            raw = root / "raw"
            generate_benchmark_episodes(raw, episodes, frames, True, seed)
        figures["episodes"] = len([p for p in Path(raw).iterdir() if p.is_dir()])
        digests = {}
        for n in jobs:
            ws = root / f"ws-jobs{n}"
            seconds, peak, code = run_measured([cli, "ingest", str(raw), "--task", "pour_balls", "-w", str(ws), "--jobs", str(n)])
            figures[f"jobs{n}_wall_s"] = seconds
            figures[f"jobs{n}_peak_rss_mb"] = peak / 2**20
            figures[f"jobs{n}_exit_code"] = code
            digests[n] = artifact_digest(ws)
        if "ray" in engines:
            ws = root / "ws-ray"
            seconds, peak, code = run_measured([cli, "ingest", str(raw), "--task", "pour_balls", "-w", str(ws), "--engine", "ray"])
            figures.update(ray_wall_s=seconds, ray_peak_rss_mb=peak / 2**20, ray_exit_code=code)
            digests["ray"] = artifact_digest(ws)
            figures[f"ray_vs_jobs{max(jobs)}_wall"] = seconds / figures[f"jobs{max(jobs)}_wall_s"]
        figures["outputs_identical"] = len(set(digests.values())) == 1
        if 1 in jobs and len(jobs) > 1:
            figures["speedup"] = figures["jobs1_wall_s"] / figures[f"jobs{max(jobs)}_wall_s"]
        if "ray" in engines:
            figures.update(ray_fixed_costs())
            figures.update(ray_scaling(cli, Path(raw), root, scaling_workers, episodes_per_worker))
    return figures


def ray_fixed_costs() -> dict[str, float]:
    """What every `--engine ray` command pays before and besides its episodes, by name (seconds)."""
    import ray

    from ved_data.engines import RayEngine
    from ved_data.engines.ray_cluster import check_cluster

    figures: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as tmp:
        started = time.perf_counter()
        ray.init(include_dashboard=False, log_to_driver=False)
        figures["ray_fixed_cluster_start_s"] = time.perf_counter() - started
        try:
            started = time.perf_counter()
            check_cluster(ray, Path(tmp) / "ws", Path(tmp), RayEngine())
            figures["ray_fixed_startup_check_s"] = time.perf_counter() - started
            started = time.perf_counter()
            ray.get(ray.remote(_import_stages).remote())
            figures["ray_fixed_cold_worker_first_task_s"] = time.perf_counter() - started
            started = time.perf_counter()
            ray.get(ray.remote(_import_stages).remote())
            figures["ray_fixed_warm_task_round_trip_s"] = time.perf_counter() - started
        finally:
            started = time.perf_counter()
            ray.shutdown()
            figures["ray_fixed_shutdown_s"] = time.perf_counter() - started
    return figures


def _import_stages() -> int:
    """A task body: what a worker imports before its first episode (the stages and their libraries)."""
    import mediapipe  # noqa: F401

    import ved_data.pipeline  # noqa: F401

    return os.getpid()


def ray_scaling(cli: str, raw: Path, root: Path, workers: Sequence[int], per_worker: int) -> dict[str, Any]:
    """Weak scaling on this machine: `per_worker` episodes per Ray worker process, W workers at once.

    The episodes are hard-linked copies of the generated ones (cycled), each its own episode. Each
    point is a whole `ingest --engine ray` command, fixed costs included.
    """
    cores = os.cpu_count() or 1
    sources = sorted(p for p in raw.iterdir() if p.is_dir())
    figures: dict[str, Any] = {"scaling_episodes_per_worker": per_worker, "scaling_cores": cores}
    for count in workers:
        copies = root / f"raw-scaling-{count}"
        for index in range(per_worker * count):
            shutil.copytree(sources[index % len(sources)], copies / f"copy_{index:03d}", copy_function=os.link)
        ws = root / f"ws-scaling-{count}"
        seconds, peak, code = run_measured([cli, "ingest", str(copies), "--task", "pour_balls", "-w", str(ws),
                                            "--engine", "ray", "--task-cpus", f"{cores / count:g}"])
        figures[f"scaling_w{count}_task_cpus"] = cores / count
        figures[f"scaling_w{count}_wall_s"] = seconds
        figures[f"scaling_w{count}_episodes_per_s"] = per_worker * count / seconds
        figures[f"scaling_w{count}_peak_rss_mb"] = peak / 2**20
        figures[f"scaling_w{count}_exit_code"] = code
        shutil.rmtree(ws, ignore_errors=True)
    first = workers[0]
    for count in workers[1:]:
        figures[f"scaling_w{count}_throughput_vs_w{first}"] = (
            figures[f"scaling_w{count}_episodes_per_s"] / figures[f"scaling_w{first}_episodes_per_s"])
    return figures
