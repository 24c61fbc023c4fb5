"""`ved-data bench jobs`: wall time and peak memory of `ved-data ingest --jobs N` on generated episodes.

Each configuration runs as a real `ved-data ingest` process into its own workspace; the resident
memory of the whole process tree (the command and its workers) is sampled while it runs. The
artifacts of every configuration are compared byte for byte with those of `--jobs 1`.
"""

from __future__ import annotations

import hashlib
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
               raw: Path | None = None, workdir: Path | None = None) -> dict[str, Any]:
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
        figures["outputs_identical"] = len(set(digests.values())) == 1
        if 1 in jobs and len(jobs) > 1:
            figures["speedup"] = figures["jobs1_wall_s"] / figures[f"jobs{max(jobs)}_wall_s"]
    return figures
