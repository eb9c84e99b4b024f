"""SB3 policies that carry their whole action head, so a saved model is the policy.

`DeadbandPolicy` is SB3's `ActorCriticPolicy` (PPO's "MlpPolicy") plus two things that used
to live outside the model, in the evaluator:

- the throttle deadband (`satavoid.env.action.deadband`, width `action_deadband`, a policy
  kwarg saved in the zip): `predict` returns the throttle the env is to fly, so
  `PPO.load("models/ppo/model.zip").predict(obs, deterministic=True)` stepping
  `gymnasium.make("satavoid/SatAvoid-v0")` flies exactly what the pipeline evaluated;
- the conjunction gate (`satavoid.env.action.gated`, factor `threat_gate`, a policy kwarg
  saved in the zip; None: no gate): the throttle is zero unless the observation shows a
  threat approaching closer than `threat_gate` collision radii;
- the throttle authority (`action_scale`, a policy kwarg: the output is scaled by it, and
  with `urgency_tca_s` the authority grows to full throttle as the top threat's time to
  closest approach shrinks: `satavoid.env.action.authority`);
- the encounter plane (`encounter_plane`, a policy kwarg): the throttle's component along
  the top threat's relative velocity is removed (`satavoid.env.action.encounter_plane`);
- batch invariance of the deterministic action: torch's CPU matmul picks kernels by batch
  size, so the mean action of one observation differs in the last bits (~1e-7) when it is
  computed inside a batch of 250 (the evaluator) rather than alone (a single env), and a
  trajectory then drifts away from the evaluated one. Deterministic `_predict` therefore
  runs the network one observation at a time: the same kernels whatever the batch.

Training is unchanged: SB3's rollouts call `forward` (stochastic samples; the raw sample is
what the buffer's log-probability needs) and the training VecEnv applies the same head
(`satavoid.env.action.action_head_of`) to what it is sent (`ActionHeadVecEnv`, with the
observation the sample was drawn on). Loading needs `satavoid` importable (the zip names
this class).
"""

from __future__ import annotations

import torch
from stable_baselines3.common.policies import ActorCriticPolicy

from satavoid.env.action import PPO_HEAD_KWARGS, action_head_of


class DeadbandPolicy(ActorCriticPolicy):
    def __init__(self, *args, action_deadband: float = 0.0, threat_gate: float | None = None,
                 action_scale: float = 1.0, urgency_tca_s: float | None = None,
                 encounter_plane: bool = False, **kwargs):
        if not 0.0 <= float(action_deadband) < 1.0:
            raise ValueError(f"action_deadband must be in [0, 1), got {action_deadband}")
        if threat_gate is not None and not float(threat_gate) > 1.0:
            raise ValueError(f"threat_gate must be None or > 1, got {threat_gate}")
        if not 0.0 < float(action_scale) <= 1.0:
            raise ValueError(f"action_scale must be in (0, 1], got {action_scale}")
        if urgency_tca_s is not None and not float(urgency_tca_s) > 0.0:
            raise ValueError(f"urgency_tca_s must be None or > 0, got {urgency_tca_s}")
        self.action_deadband = float(action_deadband)
        self.urgency_tca_s = None if urgency_tca_s is None else float(urgency_tca_s)
        self.encounter_plane = bool(encounter_plane)
        self.action_scale = float(action_scale)
        self.threat_gate = None if threat_gate is None else float(threat_gate)
        super().__init__(*args, **kwargs)

    def _get_constructor_parameters(self) -> dict:
        data = super()._get_constructor_parameters()
        data.update({k: getattr(self, k) for k in PPO_HEAD_KWARGS})
        return data

    def _predict(self, observation: torch.Tensor, deterministic: bool = False) -> torch.Tensor:
        if not deterministic or observation.shape[0] <= 1:
            return super()._predict(observation, deterministic)
        return torch.cat([super(DeadbandPolicy, self)._predict(observation[i:i + 1], True)
                          for i in range(observation.shape[0])])

    def predict(self, observation, state=None, episode_start=None, deterministic=False):
        actions, state = super().predict(observation, state, episode_start, deterministic)
        return action_head_of(actions, observation,
                              *(getattr(self, k) for k in PPO_HEAD_KWARGS)), state


def head_in_model(model) -> bool:
    """True when the model's policy applies the action head itself (DeadbandPolicy)."""
    return isinstance(getattr(model, "policy", None), DeadbandPolicy)


__all__ = ["DeadbandPolicy", "head_in_model"]
