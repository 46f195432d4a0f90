"""The learned-policy wrapper: an SB3 model (or its network), its observation statistics and its
action map, behind the baseline's ``predict``.

The action map is :class:`agents.action_map.ResidualMixer`, the statistics
:class:`agents.obs_stats.ObsNormalizer`; a saved run is loaded by :func:`agents.loading.load_policy`.

The network runs through :func:`sb3_deterministic_predictor` where it can: SB3's own modules on
the same float32 batch, without ``model.predict``'s per-call work (its recursive
``set_training_mode``, the observation checks and copies, PPO's distribution object), which is a
third of a batched rollout's time. The actions are bit for bit ``model.predict``'s
(``tests/test_learned_speed.py`` compares both on every shipped model).
"""

from __future__ import annotations

from typing import Any, Callable

import numpy as np

from agents.action_map import ResidualMixer
from agents.safe_model import SafeModel
from tether_env.envs.core import clip_array

__all__ = ["LearnedPolicy", "sb3_deterministic_predictor", "sb3_predictor_kind"]

#: ``sb3_deterministic_predictor``'s kinds: PPO/A2C's Gaussian mean straight from the network, or
#: any other non-recurrent SB3 policy's own ``_predict`` (SAC, TD3, DDPG, gSDE).
PREDICTOR_KINDS = ("actor_critic_mean", "policy_predict")


def sb3_predictor_kind(model: Any) -> str | None:
    """Which :data:`PREDICTOR_KINDS` path :func:`sb3_deterministic_predictor` takes for ``model``, or
    None when only ``model.predict`` is known to be right (recurrent or overridden predicts, dict,
    image or discrete spaces, anything that is not an SB3 algorithm)."""
    try:
        from gymnasium import spaces
        from stable_baselines3.common.base_class import BaseAlgorithm
        from stable_baselines3.common.distributions import DiagGaussianDistribution
        from stable_baselines3.common.policies import ActorCriticPolicy, BaseModel, BasePolicy
        from stable_baselines3.common.preprocessing import is_image_space
    except ImportError:  # no SB3: whatever the model is, its own predict serves it
        return None
    policy = getattr(model, "policy", None)
    safe = type(model) is SafeModel  # its predict is the policy's own
    if not (safe or isinstance(model, BaseAlgorithm)) or not isinstance(policy, BasePolicy):
        return None
    cls = type(policy)
    # Only SB3's own predict (recurrent policies override it and take a hidden state).
    if (not safe and type(model).predict is not BaseAlgorithm.predict) or cls.predict is not BasePolicy.predict \
            or cls.obs_to_tensor is not BaseModel.obs_to_tensor:
        return None
    obs_space, act_space = policy.observation_space, policy.action_space
    if not isinstance(obs_space, spaces.Box) or is_image_space(obs_space) or not isinstance(act_space, spaces.Box):
        return None
    if (isinstance(policy, ActorCriticPolicy) and type(policy.action_dist) is DiagGaussianDistribution
            and not policy.squash_output
            and cls._predict is ActorCriticPolicy._predict and cls.get_distribution is ActorCriticPolicy.get_distribution
            and cls._get_action_dist_from_latent is ActorCriticPolicy._get_action_dist_from_latent):
        return "actor_critic_mean"
    return "policy_predict"


def sb3_deterministic_predictor(model: Any) -> Callable[[np.ndarray], np.ndarray] | None:
    """``f(batch) == model.predict(batch, deterministic=True)[0]`` bit for bit, for a ``(N, n_in)``
    batch of the model's observation shape, without SB3's per-call overhead; None where
    :func:`sb3_predictor_kind` is None (then use ``model.predict``).

    It runs what ``BasePolicy.predict`` runs, on the same tensor (a contiguous copy of the batch, as
    ``obs_to_tensor``'s ``np.array``), under ``torch.no_grad()``: ``preprocess_obs`` and the
    features extractor, then for ``"actor_critic_mean"`` ``mlp_extractor.forward_actor`` and
    ``action_net`` (the mean that ``DiagGaussianDistribution.mode`` returns, without building the
    distribution), for ``"policy_predict"`` the policy's own ``_predict``; then SB3's Box
    post-processing: ``unscale_action`` for a squashed policy, else the clip to the action bounds.
    The policy is put in eval mode as ``predict`` does, but only when it is in training mode (a
    recursive ``set_training_mode`` on every call is most of SB3's overhead).

    SB3's default PPO/A2C actor (a flatten extractor on a 1-D Box, an MLP of ``Linear``, ``Tanh``
    and ``ReLU`` modules, a ``Linear`` action net) runs as the modules' own functional calls
    (``F.linear``, ``torch.tanh``, ``torch.relu``) on their current parameters: the same kernels
    without the module and extractor dispatch (``preprocess_obs`` is ``.float()``, a no-op on float32,
    and the flatten of a 2-D batch is the batch). A module with a hook on it goes through the module
    calls instead.
    """
    kind = sb3_predictor_kind(model)
    if kind is None:
        return None
    import torch as th
    from stable_baselines3.common.policies import BaseModel

    policy = model.policy
    obs_shape, act_shape = tuple(policy.observation_space.shape), tuple(policy.action_space.shape)
    low, high = policy.action_space.low, policy.action_space.high
    plain = _plain_actor_layers(policy) if kind == "actor_critic_mean" else None
    # policy.device walks the parameters on every call; a parameter's device follows .to() too.
    first_param = next(iter(policy.parameters()), None)

    def predict(batch: np.ndarray) -> np.ndarray:
        obs = np.array(batch)  # obs_to_tensor's own copy: the same contiguous tensor
        if obs.shape[1:] != obs_shape:  # not a batch of the model's observations: SB3's own error
            return model.predict(obs, deterministic=True)[0]
        if policy.training:
            policy.set_training_mode(False)
        with th.no_grad():
            t = th.as_tensor(obs, device=policy.device if first_param is None else first_param.device)
            if plain is not None and not any(plain[1]):  # no hook SB3's module calls would run
                x = t.float()  # preprocess_obs of a Box; the flatten of (N, n) is x itself
                for op, params in plain[0]:  # a Linear's current parameters (ES copies into them)
                    x = op(x) if params is None else op(x, params["weight"], params["bias"])
                actions = x
            elif kind == "actor_critic_mean":
                features = BaseModel.extract_features(policy, t, policy.pi_features_extractor)
                actions = policy.action_net(policy.mlp_extractor.forward_actor(features))
            else:
                actions = policy._predict(t, deterministic=True)
        actions = actions.cpu().numpy().reshape((-1, *act_shape))
        if policy.squash_output:
            return policy.unscale_action(actions)
        return clip_array(actions, low, high)

    predict.kind = kind  # type: ignore[attr-defined]
    predict.functional = plain is not None  # type: ignore[attr-defined]  (the layers as functional calls)
    return predict


def _plain_actor_layers(policy: Any) -> tuple[list[tuple[Callable, Any]], list[dict]] | None:
    """SB3's default actor (see :func:`sb3_deterministic_predictor`) as ``(layers, hooks)``: the
    layers ``(op, params)``, run as ``op(x, params["weight"], params["bias"])`` for a Linear (its
    ``_parameters``, the dict ``m.weight`` reads) and ``op(x)`` for an activation (``params`` None),
    and the forward-hook dicts (global, and of every module whose ``__call__`` SB3's path makes),
    which must all be empty for the direct calls; None for anything else (another extractor, module
    type or activation)."""
    import torch as th
    from stable_baselines3.common.torch_layers import FlattenExtractor, MlpExtractor
    from torch.nn.modules import module as tm

    ext = policy.pi_features_extractor
    if (type(ext) is not FlattenExtractor or type(ext.flatten) is not th.nn.Flatten or ext.flatten.start_dim != 1
            or len(policy.observation_space.shape) != 1 or type(policy.mlp_extractor) is not MlpExtractor
            or type(policy.mlp_extractor.policy_net) is not th.nn.Sequential or type(policy.action_net) is not th.nn.Linear):
        return None
    layers: list[tuple[Callable, Any]] = []
    modules = [*policy.mlp_extractor.policy_net, policy.action_net]
    for m in modules:
        if type(m) is th.nn.Linear:
            layers.append((th.nn.functional.linear, m._parameters))  # nn.Linear.forward
        elif type(m) is th.nn.Tanh:
            layers.append((th.tanh, None))  # nn.Tanh.forward
        elif type(m) is th.nn.ReLU and not m.inplace:
            layers.append((th.relu, None))  # nn.ReLU.forward (F.relu, not in place)
        else:
            return None
    called = [ext, ext.flatten, policy.mlp_extractor.policy_net, *modules]
    hooks = [tm._global_forward_hooks, tm._global_forward_pre_hooks]
    hooks += [d for m in called for d in (m._forward_hooks, m._forward_pre_hooks)]
    return layers, hooks


class LearnedPolicy:
    """An SB3 model plus (optional) observation statistics and action map, with the baseline's predict().

    Args:
        model: a loaded SB3 algorithm (anything with ``predict``).
        obs_norm: an :class:`ObsNormalizer` (or anything with ``normalize_obs``, e.g. a
            VecNormalize) or None when the model was trained on raw observations.
        name: label for tables and plots.
        residual: the policy's :class:`ResidualMixer`, or None.
        obs_dim: the number of env observation entries the model was trained on; the network
            gets a longer observation (an env that appends entries) cut to its first ``obs_dim``,
            while the action map (its base law, features and tension range) gets the full one.
            None: use the observation as given.
        use_model_predict: always call ``model.predict`` (the reference path), never
            :func:`sb3_deterministic_predictor`, which otherwise serves the deterministic actions of
            the models it covers (:attr:`net_kind`).
    """

    def __init__(self, model: Any, obs_norm: Any = None, name: str = "learned",
                 residual: "ResidualMixer | None" = None, obs_dim: int | None = None,
                 use_model_predict: bool = False):
        self.model = model
        self.obs_norm = obs_norm
        self.name = name
        self.residual = residual
        self.obs_dim = obs_dim
        self.use_model_predict = bool(use_model_predict)
        #: ``(model.policy, predictor or None)``: rebuilt if the model's policy object is replaced.
        self._net: tuple[Any, Callable | None] | None = None

    def _predictor(self) -> Callable | None:
        if self.use_model_predict:
            return None
        pol = getattr(self.model, "policy", None)
        if self._net is None or self._net[0] is not pol:
            self._net = (pol, sb3_deterministic_predictor(self.model))
        return self._net[1]

    @property
    def net_kind(self) -> str | None:
        """The network path of deterministic ``predict`` calls: one of :data:`PREDICTOR_KINDS`, or
        None for ``model.predict``."""
        fn = self._predictor()
        return None if fn is None else fn.kind  # type: ignore[attr-defined]

    def network_input(self, full: np.ndarray) -> tuple[np.ndarray, np.ndarray, Any]:
        """``(full, batch, decoded)`` of a float32 batch of env observations ``full``: the network's
        input (cut to ``obs_dim``, the action map's features, the statistics) and the action map's
        decode of the missions, which :meth:`env_action` reuses."""
        batch = full
        if self.obs_dim is not None:
            if batch.shape[-1] < self.obs_dim:
                raise ValueError(f"observation has {batch.shape[-1]} entries; this policy needs at least {self.obs_dim}")
            batch = batch[..., : self.obs_dim]
        decoded = None
        if self.residual is not None:
            decoded = self.residual.decode(full)  # once for the features and the action map
            batch = self.residual.augment(full, batch, decoded)
        if self.obs_norm is not None and getattr(self.obs_norm, "norm_obs", True):
            batch = self.obs_norm.normalize_obs(batch).astype(np.float32, copy=False)
        return full, batch, decoded

    def env_action(self, full: np.ndarray, action: Any, decoded: Any) -> np.ndarray:
        """The env's ``(N, 1)`` actions from the network's ``action`` (the action map applied)."""
        action = np.asarray(action, dtype=np.float32).reshape(full.shape[0], -1)
        if self.residual is not None:
            action = self.residual.combine(full, action, decoded)
        return action

    def predict(
        self,
        observation: np.ndarray,
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]:
        obs = np.asarray(observation, dtype=np.float32)
        single = obs.ndim == 1
        full, batch, decoded = self.network_input(obs[None] if single else obs)
        net = self._predictor() if deterministic else None  # sampling stays SB3's (its RNG draws)
        if net is not None and batch.ndim == 2:
            action = net(batch)  # a stateless policy: SB3 would hand ``state`` back unchanged
        else:
            action, state = self.model.predict(batch, state=state, episode_start=episode_start, deterministic=deterministic)
        action = self.env_action(full, action, decoded)
        return (action[0] if single else action), state


# ---------------------------------------------------------------------------------------------
# Algorithms and saved runs
# ---------------------------------------------------------------------------------------------
