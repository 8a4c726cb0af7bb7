"""Keep the best checkpoint of a PPO run, as the authors' code does (SB3 ``EvalCallback`` with a
``best_model_save_path``): π_k* is the checkpoint with the highest mean return of deterministic
rollouts on a fixed sample of goals, not simply the last one.

The first candidate is the policy as PPO starts updating it (π_k^0, after the value warm-up), so
selection never hands back a policy that did worse on the sample than the one PPO began from.
Evaluation episodes use their own environment and are not counted in PPO's steps.
"""

from __future__ import annotations

import copy
import math
from typing import Any

from stable_baselines3.common.callbacks import BaseCallback

from irpo_data.errors import InvalidData


class BestCheckpoint(BaseCallback):
    """Every ``every`` env steps of PPO proper, score the policy on ``goals`` (mean return of
    deterministic episodes, success rate on ties); at the end, load the best scored weights.

    :param task: the task whose environment and goal grid the episodes use.
    :param every: env steps between evaluations (≥ 1).
    :param goals: ``sample:N``, ``grid`` or ``keys:…`` of the task's grid.
    :param seed: seeds the goal sample and each episode.
    """

    def __init__(self, task: str, every: int, goals: str = "sample:128", seed: int = 0) -> None:
        super().__init__()
        if every < 1:
            raise InvalidData(f"checkpoint selection needs every >= 1 env steps, got {every}")
        from irpo_data.goals import load_task
        from irpo_train.rollout import choose_goals

        self.task_card = load_task(task)
        self.task, self.every, self.seed = task, int(every), int(seed)
        self.keys = choose_goals(self.task_card, goals, seed)
        self.history: list[dict[str, Any]] = []
        self.best: tuple[float, float] | None = None
        self.best_state: dict | None = None
        self.best_timesteps: int | None = None
        self._next = 0
        self._env = None

    def _score(self) -> None:
        from irpo_train.evaluate import summarise
        from irpo_train.rollout import PolicyActor, run_goals
        from irpo_train.tasks import make_env

        if self._env is None:
            self._env = make_env(self.task)
        actor = PolicyActor(self.model.policy, deterministic=True)  # predict(): eval mode
        runs = run_goals(self._env, actor, self.task_card, self.keys, self.seed)
        episodes = [ep for _, ep in runs]
        kept = [ep for ep in episodes if ep is not None]
        summary = summarise(kept, len(episodes))
        ret = summary["return_mean"] if math.isfinite(summary["return_mean"]) else -math.inf
        score = (ret, summary["success_rate"] or 0.0)
        point = {"timesteps": int(self.model.num_timesteps), "return_mean": score[0],
                 "success_rate": summary["success_rate"]}
        self.history.append(point)
        self.logger.record("select/return_mean", score[0])
        if self.best is None or score > self.best:
            self.best, self.best_timesteps = score, point["timesteps"]
            self.best_state = copy.deepcopy(self.model.policy.state_dict())

    def _warming_up(self) -> bool:
        model = self.model
        return getattr(model, "warmup_steps_done", 0) < getattr(model, "value_warmup_steps", 0)

    def _on_rollout_start(self) -> None:
        # runs before each rollout: the policy here is what the coming PPO update starts from
        if not self._warming_up() and self.model.num_timesteps >= self._next:
            self._score()
            self._next = self.model.num_timesteps + self.every

    def _on_step(self) -> bool:
        return True

    def _on_training_end(self) -> None:
        if self.history and self.history[-1]["timesteps"] != self.model.num_timesteps:
            self._score()
        if self.best_state is not None:
            self.model.policy.load_state_dict(self.best_state)
        if self._env is not None:
            self._env.close()
            self._env = None

    def checkpoint_state(self) -> tuple[dict[str, Any], dict[str, Any]]:
        """What a PPO checkpoint keeps of the selection: (JSON values, tensors)."""
        values = {"history": self.history, "best": list(self.best) if self.best else None,
                  "best_timesteps": self.best_timesteps, "next": self._next}
        return values, {"best_state": self.best_state} if self.best_state is not None else {}

    def restore_state(self, values: dict[str, Any], tensors: dict[str, Any]) -> None:
        self.history = list(values["history"])
        self.best = tuple(values["best"]) if values["best"] is not None else None
        self.best_timesteps, self._next = values["best_timesteps"], values["next"]
        self.best_state = tensors.get("best_state")

    def card(self) -> dict[str, Any]:
        """What the policy card records: the rule, the curve and the step chosen."""
        return {"rule": "best mean return of deterministic episodes", "every": self.every,
                "goals": int(len(self.keys)), "chosen_timesteps": self.best_timesteps,
                "curve": self.history}
