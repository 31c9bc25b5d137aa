"""Double DQN on Stable-Baselines3's DQN: :class:`DoubleDQN`.

SB3's DQN regresses Q(s, a) on r + γ·max_a' Q_target(s', a'). The max of noisy estimates is
biased upwards, and more so for actions whose bad outcomes are rare in the replay buffer —
in highway-env, driving faster in dense traffic. Double DQN (van Hasselt, Guez & Silver, "Deep
Reinforcement Learning with Double Q-learning", AAAI 2016) decouples the two roles of the max:
the online network chooses a' = argmax_a' Q(s', a'), the target network values it,
r + γ·Q_target(s', a'). Everything else (replay, ε-greedy exploration, the target updates, the
Huber loss, gradient clipping, the logs) is SB3's DQN unchanged: only :meth:`DoubleDQN.train`,
one gradient step's target, differs.
"""

from __future__ import annotations

import numpy as np
import torch
from stable_baselines3 import DQN
from torch.nn import functional

__all__ = ["DoubleDQN", "double_q_target"]


def double_q_target(
    online_next: torch.Tensor,
    target_next: torch.Tensor,
    rewards: torch.Tensor,
    dones: torch.Tensor,
    discounts: torch.Tensor | float,
) -> torch.Tensor:
    """The Double DQN regression target ``[B, 1]``.

    Args:
        online_next: the online network's Q-values of the next observations ``[B, A]``.
        target_next: the target network's ``[B, A]``.
        rewards: ``[B, 1]``.
        dones: ``[B, 1]``, 1 where the episode terminated at this transition.
        discounts: γ (or γⁿ per sample ``[B, 1]`` for n-step replay).
    """
    chosen = online_next.argmax(dim=1, keepdim=True)
    return rewards + (1.0 - dones) * discounts * target_next.gather(1, chosen)


class DoubleDQN(DQN):
    """SB3's DQN with the Double DQN target (:func:`double_q_target`); same arguments as DQN."""

    def train(self, gradient_steps: int, batch_size: int = 100) -> None:
        """``gradient_steps`` steps on replayed batches of ``batch_size`` transitions."""
        self.policy.set_training_mode(True)
        self._update_learning_rate(self.policy.optimizer)
        losses = []
        for _ in range(gradient_steps):
            batch = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)
            discounts = batch.discounts if batch.discounts is not None else self.gamma
            with torch.no_grad():
                target = double_q_target(
                    self.q_net(batch.next_observations),
                    self.q_net_target(batch.next_observations),
                    batch.rewards,
                    batch.dones,
                    discounts,
                )
            current = self.q_net(batch.observations).gather(1, batch.actions.long())
            loss = functional.smooth_l1_loss(current, target)
            losses.append(float(loss.item()))
            self.policy.optimizer.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(self.policy.parameters(), self.max_grad_norm)
            self.policy.optimizer.step()
        self._n_updates += gradient_steps
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/loss", float(np.mean(losses)))
