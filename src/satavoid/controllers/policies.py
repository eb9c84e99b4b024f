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
  runs the network one observation at a time: the same kernels whatever the batch. For the
  MLP with a Gaussian head it calls the layers' own ops (`F.linear`, the activation) on each
  row instead of SB3's distribution objects: the same kernels on the same one-row tensors,
  so the same bits (tested), at a fraction of the Python overhead (the training's
  validation, the evaluator and the robustness suite step this path).

Training is unchanged: SB3's rollouts call `forward` (stochastic samples; the raw sample is
what the buffer's log-probability needs) and the training VecEnv applies the same head
(`satavoid.env.action.action_head_of`) to what it is sent (`ActionHeadVecEnv`, with the
observation the sample was drawn on). Loading needs `satavoid` importable (the zip names
this class).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from gymnasium import spaces
from stable_baselines3.common.distributions import DiagGaussianDistribution
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.preprocessing import preprocess_obs
from stable_baselines3.common.torch_layers import FlattenExtractor
from torch import nn

from satavoid.env.action import PPO_HEAD_KWARGS, action_head_of

# the activations whose module forward is this one op on its input
_ACTIVATIONS = {nn.Tanh: torch.tanh, nn.ReLU: torch.relu}


def _layer_ops(modules) -> list | None:
    """The ops of an MLP's modules (Linear -> F.linear with its weight and bias, an
    activation -> its op), or None when a module is of another kind."""
    ops = []
    for m in modules:
        if type(m) is nn.Linear:
            ops.append((F.linear, (m.weight, m.bias)))
        elif type(m) in _ACTIVATIONS:
            ops.append((_ACTIVATIONS[type(m)], ()))
        else:
            return None
    return ops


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

    def _row_ops(self) -> list | None:
        """The ops from a preprocessed, flat observation row to its mean action (the policy
        MLP, then action_net), when the policy is SB3's plain MLP with a Gaussian head and
        the observation a flat Box; else None (SB3's own path)."""
        ok = (type(self.action_dist) is DiagGaussianDistribution
              and isinstance(self.observation_space, spaces.Box)
              and len(self.observation_space.shape) == 1
              and type(self.pi_features_extractor) is FlattenExtractor)
        ops = _layer_ops([*self.mlp_extractor.policy_net, self.action_net]) if ok else None
        return ops

    def _predict(self, observation: torch.Tensor, deterministic: bool = False) -> torch.Tensor:
        if not deterministic:
            return super()._predict(observation, deterministic)
        ops = self._row_ops() if observation.ndim == 2 else None
        if ops is None:
            if observation.shape[0] <= 1:
                return super()._predict(observation, deterministic)
            return torch.cat([super(DeadbandPolicy, self)._predict(observation[i:i + 1], True)
                              for i in range(observation.shape[0])])
        # SB3's get_distribution(obs).mode(): preprocess_obs (a float cast for a Box), the
        # flatten (a no-op on a flat row), the MLP, action_net; the Gaussian's mode is that
        # mean, unchanged
        x = preprocess_obs(observation, self.observation_space, self.normalize_images)
        rows = []
        for i in range(x.shape[0]):
            h = x[i:i + 1]
            for op, args in ops:
                h = op(h, *args)
            rows.append(h)
        return torch.cat(rows)

    def predict(self, observation, state=None, episode_start=None, deterministic=False):
        actions, state = super().predict(observation, state, episode_start, deterministic)
        return action_head_of(actions, observation,
                              *(getattr(self, k) for k in PPO_HEAD_KWARGS)), state


def head_in_model(model) -> bool:
    """True when the model's policy applies the action head itself (DeadbandPolicy)."""
    return isinstance(getattr(model, "policy", None), DeadbandPolicy)


__all__ = ["DeadbandPolicy", "head_in_model"]
