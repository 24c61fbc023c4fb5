"""The cue-conflict diagnostic of visual embodiment dependence (paper §"Cue-Conflict Diagnostic").

Public API:
- `action_distance`, `progress_gains`, `embodiment_following_rate` — d, (G_E, G_T, ΔG), EFR;
- `select_pairs`, `observation` — deterministic frame pairs and composited o(i→j);
- `load_policy`, `policy_factory`, `PolicyContext` — `module:function` or LeRobot policy folders;
- `DiagnosticConfig`, `run_diagnostic` — EFR per phase pair, with the o_i / o_j sanity check.
"""

from ved_data.diagnose.conflict import ConflictPair, observation, select_pairs
from ved_data.diagnose.metrics import PAPER_LAMBDA_R_M_PER_RAD, action_distance, embodiment_following_rate, progress_gains
from ved_data.diagnose.policies import PolicyContext, PolicyLoadError, first_action, load_policy, policy_factory
from ved_data.diagnose.run import DiagnosticConfig, run_diagnostic

__all__ = [
    "ConflictPair", "DiagnosticConfig", "PAPER_LAMBDA_R_M_PER_RAD", "PolicyContext", "PolicyLoadError",
    "action_distance", "embodiment_following_rate", "first_action", "load_policy", "observation",
    "policy_factory", "progress_gains", "run_diagnostic", "select_pairs",
]
