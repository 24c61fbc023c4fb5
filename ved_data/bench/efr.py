"""`ved-data bench efr`: the method's cue-conflict finding in miniature, with the reference point-cloud policy.

A generated pick-and-place task (`ved_data.bench.efr_task`; by default `subtle`, whose CER
configuration predicts task progress better than its scene does, docs/policy.md); `ved_pointnet`
trained twice through lerobot's training loop (`ved_data.policy.train`), with configuration-decorrelation augmentation (p = 0.5, the paper's
settings) and without (p = 0), same seed, steps, batches and data otherwise; then, on held-out
episodes, the Embodiment-Following Rate per phase pair (`ved_data.diagnose.run_diagnostic`, through
lerobot's factory and processors) and the validation action error d(â, a) on unconflicted frames.
The paper expects augmentation to lower the EFR where the configuration is a shortcut
(approach / transport) without costing accuracy on seen configurations.
"""

from __future__ import annotations

import logging
import os
import platform
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ved_data.bench.efr_task import EfrTaskConfig, write_task_dataset

logger = logging.getLogger(__name__)

TRAIN_REPO, VAL_REPO = "local/efr_task_train", "local/efr_task_val"
VAL_SEED_OFFSET = 1000  # held-out episodes come from another generator stream
HEADLINE_PAIRS = ((0, 2), (2, 0))  # approach / transport, both directions
# Issue #16's goal: on approach > transport, EFR with augmentation below EFR without by at least
# this much, with the validation action error with augmentation within this ratio of the other's.
GOAL_EFR_DROP = 0.2
GOAL_VAL_ERROR_RATIO = 1.10
GOAL_PAIR = "approach>transport"


@dataclass(frozen=True)
class EfrBenchConfig:
    """Size of the bench (defaults finish in minutes on a laptop CPU)."""

    train_episodes: int = 24
    val_episodes: int = 8
    steps: int = 1000
    batch_size: int = 32
    seed: int = 0
    augment_p: float = 0.5
    pairs: int = 20
    num_points: int | None = None  # None: the task variant's (every point of a frame, no subsampling)
    max_points: int = 512
    point_hidden_dims: tuple[int, ...] = (32, 64, 128)
    head_hidden_dim: int = 128
    task_variant: str = "subtle"  # see EfrTaskConfig.variant and docs/policy.md
    torch_threads: int = 1  # the model is tiny: more threads mostly spin, and the two runs must compare


def _train(config: EfrBenchConfig, dataset: Path, output: Path, p: float) -> float:
    """Train ved_pointnet with augmentation probability p in a fresh process; wall seconds."""
    dims = ",".join(str(d) for d in config.point_hidden_dims)
    command = [
        sys.executable, "-m", "ved_data.policy.train", f"--augment.p={p}", f"--augment.seed={config.seed}",
        "--policy.type=ved_pointnet", f"--dataset.repo_id={TRAIN_REPO}", f"--dataset.root={dataset}",
        "--policy.push_to_hub=false", "--policy.device=cpu", f"--policy.max_points={config.max_points}",
        f"--policy.point_hidden_dims=[{dims}]", f"--policy.head_hidden_dim={config.head_hidden_dim}",
        f"--steps={config.steps}", f"--batch_size={config.batch_size}", "--num_workers=0",
        f"--save_freq={config.steps}", f"--log_freq={max(config.steps // 10, 1)}", "--wandb.enable=false",
        f"--seed={config.seed}", f"--output_dir={output}",
    ]
    log = output.with_suffix(".log")  # lerobot's own progress and loss lines, to follow a long run
    logger.info("lerobot-train output: %s", log)
    start = time.perf_counter()
    with open(log, "w") as stream:
        done = subprocess.run(command, stdout=stream, stderr=subprocess.STDOUT, text=True, env=_training_env(config))
    seconds = time.perf_counter() - start
    if done.returncode != 0:
        raise RuntimeError(f"training (p={p}) failed; last lines of {log}:\n{log.read_text()[-3000:]}")
    return seconds


def _training_env(config: EfrBenchConfig) -> dict[str, str]:
    """The environment of a training process: `torch_threads` intra-op threads (OMP_NUM_THREADS) unless set."""
    env = dict(os.environ)
    env.setdefault("OMP_NUM_THREADS", str(config.torch_threads))
    return env


def validation_action_error(model: Path, dataset: Path) -> float:
    """Mean d(â, a) (m, the diagnostic's distance) over every frame of `dataset`, unconflicted."""
    from ved_data.augment.config import load_dataset_geometry
    from ved_data.diagnose.conflict import observation
    from ved_data.diagnose.metrics import action_distance
    from ved_data.diagnose.policies import LeRobotPolicy, first_action
    from ved_data.export.frame_table import load_frame_table

    policy = LeRobotPolicy(model)
    table = load_frame_table(dataset, VAL_REPO)
    geometry = load_dataset_geometry(dataset)
    predicted = np.stack([first_action(policy(observation(table, row, row, geometry))) for row in range(len(table))])
    return float(np.mean(action_distance(predicted, table.actions)))


GAIN_FIELDS = ("mean_g_e", "mean_g_t", "sanity_mean_d_task", "sanity_mean_d_embodiment")


def _efr_by_pair(report: dict[str, Any]) -> tuple[dict[str, float], dict[str, int], dict[str, dict[str, float]]]:
    """EFR, N and the mean gains / sanity errors (m) per phase pair, keyed "<task phase>><CER phase>"."""
    name = lambda p: f"{p['phase_i_name']}>{p['phase_j_name']}"  # noqa: E731
    pairs = report["pairs"]
    return ({name(p): p["efr"] for p in pairs}, {name(p): p["n"] for p in pairs},
            {name(p): {k: p[k] for k in GAIN_FIELDS} for p in pairs})


def bench_efr(config: EfrBenchConfig | None = None, workdir: Path | None = None) -> dict[str, Any]:
    """Figures of the bench (see the module docstring), JSON-ready."""
    from ved_data.diagnose import DiagnosticConfig, run_diagnostic
    from ved_data.retarget.phases import Phase

    config = config or EfrBenchConfig()
    with tempfile.TemporaryDirectory(prefix="ved-efr-") as tmp:
        work = Path(workdir) if workdir is not None else Path(tmp)
        train_root, val_root = work / "train", work / "val"
        logger.info("generating %d training and %d held-out episodes", config.train_episodes, config.val_episodes)
        write_task_dataset(train_root, TRAIN_REPO, EfrTaskConfig(config.train_episodes, config.seed, config.num_points, config.task_variant))
        write_task_dataset(val_root, VAL_REPO, EfrTaskConfig(config.val_episodes, config.seed + VAL_SEED_OFFSET, config.num_points, config.task_variant))
        figures: dict[str, Any] = {}
        for tag, p in (("no_aug", 0.0), ("aug", config.augment_p)):
            logger.info("training ved_pointnet %s (p=%.2f, %d steps)", tag, p, config.steps)
            output = work / f"run_{tag}"
            figures[f"train_seconds_{tag}"] = _train(config, train_root, output, p)
            model = output / "checkpoints" / "last" / "pretrained_model"
            report = run_diagnostic(val_root, str(model), DiagnosticConfig(n_pairs=config.pairs, seed=config.seed, rgb="none"), VAL_REPO)
            figures[f"efr_{tag}"], figures[f"efr_n_{tag}"], figures[f"gains_{tag}"] = _efr_by_pair(report)
            figures[f"efr_overall_{tag}"] = report["efr_overall"]
            figures[f"val_action_error_{tag}"] = validation_action_error(model, val_root)
        for i, j in HEADLINE_PAIRS:
            key = f"{Phase(i).name.lower()}>{Phase(j).name.lower()}"
            if key in figures["efr_aug"] and key in figures["efr_no_aug"]:
                figures[f"efr_drop_{key}"] = figures["efr_no_aug"][key] - figures["efr_aug"][key]
        ratio = figures["val_action_error_aug"] / figures["val_action_error_no_aug"]
        figures["val_action_error_ratio_aug_over_no_aug"] = ratio
        drop = figures.get(f"efr_drop_{GOAL_PAIR}", float("nan"))
        figures["goal_met"] = bool(drop >= GOAL_EFR_DROP and ratio <= GOAL_VAL_ERROR_RATIO)
        figures["goal"] = f"efr_drop_{GOAL_PAIR} >= {GOAL_EFR_DROP} and val_action_error_ratio_aug_over_no_aug <= {GOAL_VAL_ERROR_RATIO}"
        figures["config"] = asdict(config)
        figures["machine"] = f"{platform.machine()}, {os.cpu_count()} CPU cores ({platform.processor() or platform.platform()}), CPU training"
    return figures
