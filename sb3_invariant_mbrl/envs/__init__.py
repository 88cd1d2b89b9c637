"""
Gymnasium envs of this package, registered on import of ``sb3_invariant_mbrl``: the spurious-correlation
testbed (``SpuriousCorrelation-v0``, ``SpuriousCorrelation-Large-v0``) and MBPO's truncated Humanoid
(``HumanoidTruncatedObs-v4``, ``-v5``).
"""

from sb3_invariant_mbrl.envs.mbpo_humanoid import MBPO_ENV_IDS, MBPOHumanoidObservation, register_mbpo_envs
from sb3_invariant_mbrl.envs.spurious import TESTBED_ENVS, SpuriousCorrelationEnv, register_testbed_envs

register_testbed_envs()
register_mbpo_envs()

__all__ = [
    "MBPO_ENV_IDS",
    "TESTBED_ENVS",
    "MBPOHumanoidObservation",
    "SpuriousCorrelationEnv",
    "register_mbpo_envs",
    "register_testbed_envs",
]
