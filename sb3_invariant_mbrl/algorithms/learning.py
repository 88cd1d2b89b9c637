"""
What SACSVG and TQCSVG add around SB3's ``learn()``: ``total_timesteps`` defaults to the paper's length, a CPU run
of a GPU-sized preset gets the cost estimate's callback, the TensorBoard run is named after the class, and where SB3
is about to reset the envs mid-episode the replay buffer's newest row is marked as an episode break.
"""

from typing import Any, TypeVar

from stable_baselines3.common.type_aliases import MaybeCallback

from sb3_invariant_mbrl.algorithms.cost_estimate import with_cost_estimate
from sb3_invariant_mbrl.buffers import mark_episode_break

SelfLearn = TypeVar("SelfLearn", bound="LearnMixin")

#: Steps ``learn()`` runs when called without ``total_timesteps``: the paper reports its tables at 200k steps.
DEFAULT_TOTAL_TIMESTEPS = 200_000


class LearnMixin:
    """
    The learn boundaries of :class:`~sb3_invariant_mbrl.algorithms.world_model_mixin.WorldModelMixin` (one of its
    bases, so it goes before the SB3 algorithm): overrides of SB3's ``learn`` and ``_setup_learn``.
    """

    def learn(
        self: SelfLearn,
        total_timesteps: int = DEFAULT_TOTAL_TIMESTEPS,
        callback: MaybeCallback = None,
        log_interval: int = 4,
        tb_log_name: str | None = None,
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfLearn:
        """
        See SB3's ``learn``; ``total_timesteps`` defaults to ``DEFAULT_TOTAL_TIMESTEPS`` (200k). On a CPU, with a
        preset sized for a GPU, it warns once when its first training steps project a long run (``cost_warning_hours``).
        """
        return super().learn(
            total_timesteps=total_timesteps,
            callback=with_cost_estimate(self, callback),
            log_interval=log_interval,
            tb_log_name=tb_log_name or type(self).__name__,
            reset_num_timesteps=reset_num_timesteps,
            progress_bar=progress_bar,
        )

    def _setup_learn(
        self,
        total_timesteps: int,
        callback: MaybeCallback = None,
        reset_num_timesteps: bool = True,
        tb_log_name: str = "run",
        progress_bar: bool = False,
    ) -> tuple[int, Any]:
        if self.replay_buffer is not None and (reset_num_timesteps or self._last_obs is None):
            mark_episode_break(self.replay_buffer)  # SB3 is about to reset the envs mid-episode
        return super()._setup_learn(total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar)
