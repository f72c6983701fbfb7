"""pcm: adaptive position control of pneumatic continuum manipulators.

The Python face of the pcm workspace: a Gymnasium reaching environment over the physics twin or
a trained LSTM surrogate, its vectorised form, the twin, the surrogate, the task distribution,
policies written by ``pcm meta-train``/``pcm adapt --save`` (`Policy`), MCAP logs
(`read_log`), and the whole pipeline over the CLI's Rust code: `babble` → `Surrogate.train` →
`meta_train` → `adapt` → `evaluate`, with configurations that round-trip with the CLI's TOML
(`pcm.config`) and Ray Tune sweeps (`pcm.sweep`, needs ``pcm[ray]``). Everything runs natively
(Rust); units are mm for positions and kPa for pressures.

>>> import gymnasium as gym, pcm
>>> env = gym.make("pcm/Reach-v0", target=(0.0, 80.0, 740.0))
>>> obs, info = env.reset(seed=0)
"""

from __future__ import annotations

import gymnasium as _gym

from pcm import _pcm, config
from pcm._pcm import (
    HARDWARE_TASK,
    PAPER_TASK_1,
    PAPER_TASK_2,
    Policy,
    Surrogate,
    TaskDistribution,
    Twin,
)
from pcm.env import ENV_ID, ReachEnv, VecReachEnv
from pcm.logs import CutOffLogWarning, read_log
from pcm.pipeline import (
    AdaptResult,
    Dataset,
    Evaluation,
    MetaTrainResult,
    adapt,
    babble,
    evaluate,
    meta_train,
    train_surrogate,
)

__version__: str = _pcm.__version__

__all__ = [
    "AdaptResult",
    "CutOffLogWarning",
    "Dataset",
    "Evaluation",
    "MetaTrainResult",
    "ENV_ID",
    "HARDWARE_TASK",
    "PAPER_TASK_1",
    "PAPER_TASK_2",
    "Policy",
    "ReachEnv",
    "Surrogate",
    "TaskDistribution",
    "Twin",
    "VecReachEnv",
    "__version__",
    "adapt",
    "babble",
    "config",
    "evaluate",
    "meta_train",
    "read_log",
    "train_surrogate",
]

if ENV_ID not in _gym.registry:
    _gym.register(
        id=ENV_ID,
        entry_point="pcm.env:ReachEnv",
        vector_entry_point="pcm.env:VecReachEnv",
        # The environment truncates at its own horizon (default 10 steps); no TimeLimit wrapper.
        max_episode_steps=None,
        nondeterministic=False,
    )
