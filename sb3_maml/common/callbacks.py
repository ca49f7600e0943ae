"""Callbacks for MAML runs (and any SB3 algorithm): a budget in meta-iterations, checkpoints between
meta-iterations, and per-episode returns.

The zoo YAMLs name them by their export (``callback: sb3_maml.StopAfterMetaIterations``), so stock rl_zoo3
and ``carml_tools.zoo`` both load them.
"""

from __future__ import annotations

from typing import Any

from stable_baselines3.common.callbacks import BaseCallback, CheckpointCallback
from stable_baselines3.common.logger import TensorBoardOutputFormat

from sb3_maml.common.meta_algorithm import MetaAlgorithm


class EpisodeReturnLogger(BaseCallback):
    """Write every finished episode's return and length to TensorBoard, indexed by episode number.

    SB3 logs only ``rollout/ep_rew_mean`` (a running mean, against timesteps) and keeps the episode count
    out of TensorBoard; the paper plots TD3's return per episode. The zoo YAMLs add this callback
    (``callback: sb3_maml.EpisodeReturnLogger``); it reads the ``episode`` info that Monitor
    and VecMonitor add, so it works with any SB3 algorithm.
    """

    def __init__(self, verbose: int = 0) -> None:
        super().__init__(verbose)
        self.n_episodes = 0

    def _on_step(self) -> bool:
        writers = [f.writer for f in self.logger.output_formats if isinstance(f, TensorBoardOutputFormat)]
        for info in self.locals.get("infos", []):
            episode = info.get("episode")
            if episode is None:
                continue
            self.n_episodes += 1
            for writer in writers:
                writer.add_scalar("episode/return", float(episode["r"]), self.n_episodes)
                writer.add_scalar("episode/length", float(episode["l"]), self.n_episodes)
        return True

    def _on_training_end(self) -> None:
        for f in self.logger.output_formats:
            if isinstance(f, TensorBoardOutputFormat):
                f.writer.flush()


class StopAfterMetaIterations(BaseCallback):
    """Stop MAML after ``max_meta_iterations`` meta-iterations (the paper's budget is 200).

    rl_zoo3 budgets in ``n_timesteps``; a meta-iteration steps a varying number of transitions (episodes
    end early on collisions), so the MAML YAMLs give the timestep bound of 200 full-length iterations and
    this callback ends the run at the 200th. MAML calls ``on_rollout_start`` once per meta-iteration and
    abandons an iteration whose ``on_step`` returns False, so only one vectorized step is wasted. On MAML
    and ProMP the count is the model's ``meta_iterations_this_run`` (saved in its zip), so a run continued
    from a checkpoint (``learn(..., reset_num_timesteps=False)``) stops where the straight one stops.
    """

    def __init__(self, max_meta_iterations: int, verbose: int = 0) -> None:
        super().__init__(verbose)
        if isinstance(max_meta_iterations, bool) or not isinstance(max_meta_iterations, int):
            raise TypeError(f"max_meta_iterations must be an int, got {max_meta_iterations!r}")
        if max_meta_iterations < 1:
            raise ValueError(f"max_meta_iterations must be >= 1, got {max_meta_iterations}")
        self.max_meta_iterations = max_meta_iterations
        self.meta_iterations_started = 0

    def _on_rollout_start(self) -> None:
        if isinstance(self.model, MetaAlgorithm):  # counted on the model, which a checkpoint carries
            self.meta_iterations_started = self.model.meta_iterations_this_run + 1
        else:
            self.meta_iterations_started += 1

    def _on_step(self) -> bool:
        return self.meta_iterations_started <= self.max_meta_iterations


def _iterates(model: Any) -> bool:
    """Whether ``model`` trains in iterations that a checkpoint must not split (MAML, ProMP, PEARL): those
    call ``on_rollout_start`` once per iteration."""
    return isinstance(model, MetaAlgorithm) or bool(getattr(model, "trains_in_iterations", False))


class MetaCheckpointCallback(CheckpointCallback):
    """SB3's ``CheckpointCallback`` that saves MAML, ProMP and PEARL only between (meta-)iterations.

    A checkpoint written during a meta-iteration's sampling counts that iteration's transitions without its
    step, so a run continued from it would not equal the straight run. Here a save is due each time the
    transitions counted cross a multiple of ``save_freq`` x ``n_envs`` (SB3's ``save_freq`` is in vector
    steps; rl_zoo3's ``--save-freq`` in transitions, which it divides by ``n_envs``), and is written at the
    start of the next meta-iteration (``on_rollout_start``: the previous outer step and its logs are done),
    named by the transitions counted then. Counting transitions, not rank 0's vector steps, keeps the
    checkpoints where they are at any world size (under torchrun rank 0 steps its tasks only). Any other
    algorithm saves as SB3's does. ``carml_tools.zoo train`` gives it to rl_zoo3 for ``--save-freq``, and
    ``--resume`` continues from one of its zips exactly (docs/guide/rl_zoo.md).
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._saved_through = 0

    def _every(self) -> int:
        return self.save_freq * self.model.n_envs

    def _on_training_start(self) -> None:
        if _iterates(self.model):  # a continued run: the multiples it has passed are done
            self._saved_through = self.model.num_timesteps // self._every()

    def _on_step(self) -> bool:
        return True if _iterates(self.model) else super()._on_step()

    def _on_rollout_start(self) -> None:
        if not _iterates(self.model):
            return
        # The callback's count was last set at an on_step, before a data-parallel phase adds the other ranks'.
        self.num_timesteps = self.model.num_timesteps
        crossed = self.num_timesteps // self._every()
        if crossed > self._saved_through:
            self._saved_through = crossed
            path = self._checkpoint_path(extension="zip")
            self.model.save(path)
            if self.verbose >= 2:
                print(f"Saving model checkpoint to {path}")
