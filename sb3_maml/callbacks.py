"""Callbacks for MAML runs (and any SB3 algorithm): a budget in meta-iterations, and per-episode returns.

The zoo YAMLs name them (``callback: sb3_maml.callbacks.StopAfterMetaIterations``), so stock rl_zoo3 and
``carml_tools.zoo`` both load them.
"""

from __future__ import annotations

from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import TensorBoardOutputFormat


class EpisodeReturnLogger(BaseCallback):
    """Write every finished episode's return and length to TensorBoard, indexed by episode number.

    SB3 logs only ``rollout/ep_rew_mean`` (a running mean, against timesteps) and keeps the episode count
    out of TensorBoard; the paper plots TD3's return per episode. The zoo YAMLs add this callback
    (``callback: sb3_maml.callbacks.EpisodeReturnLogger``); it reads the ``episode`` info that Monitor and
    VecMonitor add, so it works with any SB3 algorithm.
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
    abandons an iteration whose ``on_step`` returns False, so only one vectorized step is wasted.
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
        self.meta_iterations_started += 1

    def _on_step(self) -> bool:
        return self.meta_iterations_started <= self.max_meta_iterations
