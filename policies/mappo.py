"""MAPPO, the on-policy baseline of SPEC §11 (Yu et al. 2022, the `on-policy` repository).

A stochastic actor per agent (a categorical offloading target over K_max GER
slots + the airship, and a Beta local share ς), a centralised value per agent
on the concatenation of all agents' observations, GAE(λ), the clipped
surrogate, a Huber value loss with value clipping and running value
normalisation (the reference's `ValueNorm`). Numpy in, numpy out; the policy
knows nothing of the world beyond array shapes.

Shapes: the API takes (W, U, …) arrays for W worlds × U agents and rollouts
with a leading slot axis (T, W, U, …). Inside, tensors carry the agent axis
first, (U, B, …), as `AgentMLP` wants.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn
from torch.distributions import Beta, Categorical

from . import settings
from .nets import AgentMLP

# Logit given to invalid GER slots: finite, so the categorical's entropy and
# log-probs stay finite (the reference uses −1e10 for unavailable actions).
MASKED_LOGIT = -1e10
# Shares are kept this far inside (0, 1) so the Beta log-density stays finite.
SHARE_EPS = 1e-6


@dataclass
class MAPPOConfig:
    """Settings of MAPPO (SPEC §11). Those `MADDPGConfig` has as well carry its names; checkpoints
    store these fields by name, and `settings.current_names` reads the former ones."""

    lr_actor: float = 5e-4
    """Adam learning rate of the actors (reference `lr`; former name `actor_lr`)."""
    lr_critic: float = 5e-4
    """Adam learning rate of the centralised values (reference and former name `critic_lr`)."""
    adam_eps: float = 1e-5
    """Adam ε (reference `opti_eps`)."""
    ppo_epochs: int = 5
    """Passes over each rollout."""
    minibatches: int = 1
    """Minibatches per pass; the T·W samples of every agent are split alike."""
    clip: float = 0.2
    """PPO ratio clip ε, also the value-clip range in normalised units."""
    clip_value: bool = True
    """Clip the value prediction around the rollout's value (reference `use_clipped_value_loss`)."""
    gamma: float = 0.9
    """Discount γ_m (SPEC §9)."""
    gae_lambda: float = 0.95
    """GAE λ."""
    entropy_coef: float = 0.01
    """Weight of the entropy bonus (categorical + Beta entropies summed)."""
    value_coef: float = 1.0
    """Weight of the value loss."""
    huber_delta: float = 10.0
    """Huber δ of the value loss, in normalised units."""
    grad_clip: float = 10.0
    """Global gradient-norm clip, applied to actor and critic separately (reference and former
    name `max_grad_norm`)."""
    hidden: int = 256
    """Hidden units per layer (SPEC §10: one 256-unit layer)."""
    layers: int = 1
    """Hidden layers of actor and critic."""
    use_value_norm: bool = True
    """Predict values in running-normalised units (reference `use_valuenorm`)."""
    value_norm_beta: float = 0.99999
    """Decay of the value normaliser's running moments (reference default)."""
    norm_advantages: bool = True
    """Standardise advantages per agent over the rollout before the update."""
    share_policy: bool = False
    """One actor and one critic for all agents (inputs get a one-hot agent id) instead of one per agent."""

    def __post_init__(self) -> None:
        settings.check(
            self,
            positive=(
                "lr_actor",
                "lr_critic",
                "adam_eps",
                "ppo_epochs",
                "minibatches",
                "clip",
                "huber_delta",
                "grad_clip",
                "hidden",
                "layers",
            ),
            nonneg=("entropy_coef", "value_coef"),
            unit=("gamma", "gae_lambda"),
            open_unit=("value_norm_beta",),
        )


# -- the pieces, one equation each ------------------------------------------------------


def gae(
    reward: np.ndarray, value: np.ndarray, gamma: float, lam: float, done: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """GAE(λ) over a rollout (T, …): returns (advantage, return), both (T, …).

    δ_t = r_t + γ (1 − d_t) V_{t+1} − V_t,  A_t = δ_t + γ λ (1 − d_t) A_{t+1},
    return_t = A_t + V_t. `done` (T, …) marks the slots that end an episode
    terminally; by default only the last one does, so nothing is bootstrapped
    past the rollout.
    """
    reward = np.asarray(reward, dtype=np.float64)
    value = np.asarray(value, dtype=np.float64)
    if done is None:
        done = np.zeros(reward.shape[0], bool)
        done[-1] = True
    cont = 1.0 - np.broadcast_to(
        np.asarray(done, dtype=np.float64).reshape(np.shape(done) + (1,) * (reward.ndim - np.ndim(done))), reward.shape
    )
    adv = np.zeros_like(reward)
    next_value = np.zeros_like(reward[0])
    next_adv = np.zeros_like(reward[0])
    for t in reversed(range(reward.shape[0])):
        delta = reward[t] + gamma * cont[t] * next_value - value[t]
        next_adv = adv[t] = delta + gamma * lam * cont[t] * next_adv
        next_value = value[t]
    return adv, adv + value


def clipped_surrogate(
    logprob: torch.Tensor, old_logprob: torch.Tensor, advantage: torch.Tensor, clip: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """PPO's loss −E[min(ρ A, clip(ρ, 1 − ε, 1 + ε) A)], ρ = π/π_old; returns (loss, ρ)."""
    ratio = torch.exp(logprob - old_logprob)
    surr1 = ratio * advantage
    surr2 = torch.clamp(ratio, 1.0 - clip, 1.0 + clip) * advantage
    return -torch.min(surr1, surr2).mean(), ratio


def value_loss(
    value: torch.Tensor, old_value: torch.Tensor, target: torch.Tensor, clip: float | None, delta: float
) -> torch.Tensor:
    """Huber value loss, pessimistic max with the clipped prediction (reference `cal_value_loss`)."""
    loss = F.huber_loss(value, target, reduction="none", delta=delta)
    if clip is not None:
        clipped = old_value + (value - old_value).clamp(-clip, clip)
        loss = torch.max(loss, F.huber_loss(clipped, target, reduction="none", delta=delta))
    return loss.mean()


class ValueNorm(nn.Module):
    """Running mean/std of the returns per agent (the reference's `ValueNorm`).

    Debiased exponential moments with decay β; the variance is floored at 1e-2
    as in the reference. Tensors carry the agent axis first: (U, …).
    """

    def __init__(self, agents: int, beta: float = 0.99999, epsilon: float = 1e-5):
        super().__init__()
        self.beta, self.epsilon = beta, epsilon
        # float64: with β this close to 1 the float32 moments would drift.
        self.register_buffer("running_mean", torch.zeros(agents, 1, dtype=torch.float64))
        self.register_buffer("running_mean_sq", torch.zeros(agents, 1, dtype=torch.float64))
        self.register_buffer("debiasing_term", torch.zeros((), dtype=torch.float64))

    def mean_var(self) -> tuple[torch.Tensor, torch.Tensor]:
        debias = self.debiasing_term.clamp(min=self.epsilon)
        mean = self.running_mean / debias
        var = (self.running_mean_sq / debias - mean**2).clamp(min=1e-2)
        return mean, var

    @torch.no_grad()
    def update(self, x: torch.Tensor) -> None:
        """Fold a batch x (U, B) into the running moments."""
        x = x.double().reshape(x.shape[0], -1)
        self.running_mean.mul_(self.beta).add_(x.mean(1, keepdim=True) * (1 - self.beta))
        self.running_mean_sq.mul_(self.beta).add_((x**2).mean(1, keepdim=True) * (1 - self.beta))
        self.debiasing_term.mul_(self.beta).add_(1 - self.beta)

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        mean, var = self.mean_var()
        return ((x.double() - mean) / var.sqrt()).to(x.dtype)

    def denormalize(self, x: torch.Tensor) -> torch.Tensor:
        mean, var = self.mean_var()
        return (x.double() * var.sqrt() + mean).to(x.dtype)


# -- networks -------------------------------------------------------------------------


class PerAgent(nn.Module):
    """An `AgentMLP` for every agent, or one shared by all with a one-hot agent id appended.

    x (U, B, fan_in) → (U, B, fan_out) in both cases.
    """

    def __init__(self, agents: int, fan_in: int, fan_out: int, config: MAPPOConfig, out_gain: float):
        super().__init__()
        self.agents, self.shared = agents, config.share_policy
        nets = 1 if self.shared else agents
        extra = agents if self.shared else 0
        self.mlp = AgentMLP(
            nets, fan_in + extra, fan_out, config.hidden, config.layers, orthogonal=True, out_gain=out_gain
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not self.shared:
            return self.mlp(x)
        u, b, _ = x.shape
        ids = torch.eye(u, dtype=x.dtype)[:, None, :].expand(u, b, u)
        return self.mlp(torch.cat([x, ids], dim=-1).reshape(1, u * b, -1)).reshape(u, b, -1)


class Actor(nn.Module):
    """π(target, ς | o_u): K_max + 1 masked target logits and a Beta(α, β) share, α, β > 1."""

    def __init__(self, agents: int, obs_dim: int, k_max: int, config: MAPPOConfig):
        super().__init__()
        self.net = PerAgent(agents, obs_dim, k_max + 3, config, out_gain=0.01)

    def forward(self, obs: torch.Tensor, valid: torch.Tensor) -> tuple[Categorical, Beta]:
        """obs (U, B, N), valid (U, B, K + 1) bool → distributions with batch shape (U, B)."""
        out = self.net(obs)
        logits = out[..., :-2].masked_fill(~valid, MASKED_LOGIT)
        conc = F.softplus(out[..., -2:]) + 1.0  # α, β ≥ 1: a unimodal Beta, no mass piled at 0 or 1
        return Categorical(logits=logits), Beta(conc[..., 0], conc[..., 1])

    def evaluate(self, obs, valid, target, share) -> tuple[torch.Tensor, torch.Tensor]:
        """log π(target, ς | o) and the entropy, (U, B) each: the two factors' sums."""
        cat, beta = self(obs, valid)
        share = share.clamp(SHARE_EPS, 1.0 - SHARE_EPS)
        return cat.log_prob(target) + beta.log_prob(share), cat.entropy() + beta.entropy()


class Critic(nn.Module):
    """V_u(s) per agent on the global state s = all agents' observations concatenated."""

    def __init__(self, agents: int, obs_dim: int, config: MAPPOConfig):
        super().__init__()
        self.agents = agents
        self.net = PerAgent(agents, agents * obs_dim, 1, config, out_gain=1.0)

    def forward(self, state: torch.Tensor) -> torch.Tensor:
        """state (B, U·N) → values (U, B), in normalised units when value normalisation is on."""
        return self.net(state.expand(self.agents, -1, -1)).squeeze(-1)


# -- the learner ----------------------------------------------------------------------


def _valid_targets(mask: np.ndarray) -> np.ndarray:
    """(…, K) GER-slot mask → (…, K + 1) with the airship (last) always valid (S26)."""
    return np.concatenate([mask, np.ones(mask.shape[:-1] + (1,), bool)], axis=-1)


class MAPPO:
    """MAPPO learner for U agents with observations of size N and K_max GER slots."""

    algo = "mappo"

    def __init__(self, agents: int, obs_dim: int, k_max: int, config: MAPPOConfig | None = None, seed: int = 0):
        self.config = cfg = config or MAPPOConfig()
        if cfg.ppo_epochs < 1 or cfg.minibatches < 1:
            raise ValueError("ppo_epochs and minibatches must be at least 1")
        self.agents, self.obs_dim, self.k_max = agents, obs_dim, k_max
        torch.manual_seed(seed)  # network initialisation draws from torch's global stream
        # Action sampling and minibatch shuffles use a private generator. A numpy
        # one: torch's Beta (Gamma) sampler accepts no torch.Generator.
        self.rng = np.random.default_rng(seed)
        self.actor = Actor(agents, obs_dim, k_max, cfg)
        self.critic = Critic(agents, obs_dim, cfg)
        self.value_norm = ValueNorm(agents, cfg.value_norm_beta) if cfg.use_value_norm else None
        self.actor_optim = torch.optim.Adam(self.actor.parameters(), lr=cfg.lr_actor, eps=cfg.adam_eps)
        self.critic_optim = torch.optim.Adam(self.critic.parameters(), lr=cfg.lr_critic, eps=cfg.adam_eps)
        self.updates = 0  # gradient steps taken so far (train.py logs it as charts/updates)

    # -- value units --------------------------------------------------------------
    def normalize(self, v: torch.Tensor) -> torch.Tensor:
        return self.value_norm.normalize(v) if self.value_norm is not None else v

    def denormalize(self, v: torch.Tensor) -> torch.Tensor:
        return self.value_norm.denormalize(v) if self.value_norm is not None else v

    # -- layout helpers: numpy (…, U, F) ↔ torch (U, B, F) ------------------------
    def _inputs(self, obs: np.ndarray, mask: np.ndarray):
        """obs (…, U, N), mask (…, U, K) → obs (U, B, N), valid (U, B, K + 1), state (B, U·N)."""
        obs = np.asarray(obs, dtype=np.float32)
        mask = np.asarray(mask, dtype=bool)
        u, n, k = self.agents, self.obs_dim, self.k_max
        if obs.shape[-2:] != (u, n) or mask.shape[-2:] != (u, k) or obs.shape[:-1] != mask.shape[:-1]:
            raise ValueError(f"obs {obs.shape} / mask {mask.shape} do not match (…, {u}, {n}) / (…, {u}, {k})")
        obs = obs.reshape(-1, u, n)
        obs_t = torch.from_numpy(obs).transpose(0, 1)
        valid = torch.from_numpy(_valid_targets(mask.reshape(-1, u, k))).transpose(0, 1)
        state = torch.from_numpy(obs.reshape(-1, u * n))
        return obs_t, valid, state

    def _to_agent_first(self, x: np.ndarray, dtype) -> torch.Tensor:
        """(…, U) → (U, B)."""
        return torch.as_tensor(np.asarray(x).reshape(-1, self.agents), dtype=dtype).T.contiguous()

    # -- acting -------------------------------------------------------------------
    @torch.no_grad()
    def act(self, obs: np.ndarray, mask: np.ndarray, deterministic: bool = False) -> dict[str, np.ndarray]:
        """obs (W, U, N), mask (W, U, K) → "target" (W, U) int64 in 0…K (K = airship),
        "share" (W, U) ς ∈ [0, 1], "logprob" (W, U), "value" (W, U) in return units."""
        w = np.shape(obs)[0]
        obs_t, valid, state = self._inputs(obs, mask)
        cat, beta = self.actor(obs_t, valid)
        if deterministic:
            target = cat.logits.argmax(-1)
            share = beta.mean
        else:
            # Gumbel-max over the valid logits only, so a masked slot can never win.
            logits = np.where(valid.numpy(), cat.logits.double().numpy(), -np.inf)
            target = torch.from_numpy(np.argmax(logits + self.rng.gumbel(size=logits.shape), axis=-1))
            share = torch.from_numpy(
                self.rng.beta(beta.concentration1.double().numpy(), beta.concentration0.double().numpy())
            ).float()
        share = share.clamp(SHARE_EPS, 1.0 - SHARE_EPS)
        logprob = cat.log_prob(target) + beta.log_prob(share)
        value = self.denormalize(self.critic(state))

        def out(x: torch.Tensor) -> np.ndarray:  # (U, W) → (W, U)
            return x.T.reshape(w, self.agents).numpy().copy()

        return {
            "target": out(target).astype(np.int64),
            "share": out(share).astype(np.float64),
            "logprob": out(logprob),
            "value": out(value),
        }

    # -- learning -----------------------------------------------------------------
    def update(self, rollout: dict[str, np.ndarray]) -> dict[str, float]:
        """One PPO update from a rollout with a leading slot axis T (see module docstring).

        Keys: "obs" (T, W, U, N), "mask" (T, W, U, K), "target", "share",
        "logprob", "value" (return units, as `act` gives it), "reward", all
        (T, W, U); optional "done" (T,) or (T, W) marking terminal slots
        (default: the last slot ends every world's episode).
        """
        cfg = self.config
        reward = np.asarray(rollout["reward"], dtype=np.float64)
        if reward.ndim != 3 or reward.shape[2] != self.agents:
            raise ValueError(f"reward must be (T, W, {self.agents}), got {reward.shape}")
        batch = reward.shape[0] * reward.shape[1]
        if batch < cfg.minibatches:
            raise ValueError(f"{batch} samples per agent cannot fill {cfg.minibatches} minibatches")

        # GAE on values in return units: the rollout's values are already denormalised.
        advantage, returns = gae(reward, rollout["value"], cfg.gamma, cfg.gae_lambda, rollout.get("done"))
        obs, valid, state = self._inputs(rollout["obs"], rollout["mask"])
        target = self._to_agent_first(rollout["target"], torch.int64)
        share = self._to_agent_first(rollout["share"], torch.float32)
        old_logprob = self._to_agent_first(rollout["logprob"], torch.float32)
        old_value = self._to_agent_first(rollout["value"], torch.float32)
        returns = self._to_agent_first(returns, torch.float32)
        advantage = self._to_agent_first(advantage, torch.float32)
        if cfg.norm_advantages:
            advantage = (advantage - advantage.mean(1, keepdim=True)) / (advantage.std(1, keepdim=True) + 1e-5)
        # The value clip is in normalised units; the normaliser has not moved since `act`.
        old_value_n = self.normalize(old_value)

        stats = {k: 0.0 for k in ("policy", "value", "entropy", "approx_kl", "clipfrac")}
        steps = 0
        for _ in range(cfg.ppo_epochs):
            for idx in np.array_split(self.rng.permutation(batch), cfg.minibatches):
                idx = torch.from_numpy(idx)
                logprob, entropy = self.actor.evaluate(obs[:, idx], valid[:, idx], target[:, idx], share[:, idx])
                pg_loss, ratio = clipped_surrogate(logprob, old_logprob[:, idx], advantage[:, idx], cfg.clip)
                entropy = entropy.mean()

                value = self.critic(state[idx])
                if self.value_norm is not None:
                    self.value_norm.update(returns[:, idx])  # as the reference: per minibatch, before the loss
                v_loss = value_loss(
                    value,
                    old_value_n[:, idx],
                    self.normalize(returns[:, idx]),
                    cfg.clip if cfg.clip_value else None,
                    cfg.huber_delta,
                )

                self.actor_optim.zero_grad()
                self.critic_optim.zero_grad()
                (pg_loss - cfg.entropy_coef * entropy + cfg.value_coef * v_loss).backward()
                nn.utils.clip_grad_norm_(self.actor.parameters(), cfg.grad_clip)
                nn.utils.clip_grad_norm_(self.critic.parameters(), cfg.grad_clip)
                self.actor_optim.step()
                self.critic_optim.step()

                with torch.no_grad():
                    logratio = logprob - old_logprob[:, idx]
                    stats["approx_kl"] += ((ratio - 1) - logratio).mean().item()  # Schulman's k3 estimator
                    stats["clipfrac"] += ((ratio - 1).abs() > cfg.clip).float().mean().item()
                stats["policy"] += pg_loss.item()
                stats["value"] += v_loss.item()
                stats["entropy"] += entropy.item()
                steps += 1
        self.updates += steps

        with torch.no_grad():
            pred = self.denormalize(self.critic(state))
            var = returns.var()
            explained = (1 - (returns - pred).var() / var).item() if var > 0 else float("nan")
        logs = {f"losses/{k}": v / steps for k, v in stats.items()}
        logs["losses/explained_variance"] = explained
        logs["charts/updates"] = float(steps)
        return logs

    # -- checkpoints --------------------------------------------------------------
    def state_dict(self) -> dict:
        """Everything needed to resume exactly: networks, optimisers, value normaliser, sampler."""
        return {
            "algo": self.algo,
            "config": asdict(self.config),
            "agents": self.agents,
            "obs_dim": self.obs_dim,
            "k_max": self.k_max,
            "actor": self.actor.state_dict(),
            "critic": self.critic.state_dict(),
            "actor_optim": self.actor_optim.state_dict(),
            "critic_optim": self.critic_optim.state_dict(),
            "value_norm": self.value_norm.state_dict() if self.value_norm is not None else None,
            "rng": self.rng.bit_generator.state,
            "updates": self.updates,
        }

    def load_state_dict(self, d: dict) -> None:
        mine = (self.algo, asdict(self.config), self.agents, self.obs_dim, self.k_max)
        theirs = (d["algo"], settings.current_names(d["config"]), d["agents"], d["obs_dim"], d["k_max"])
        if mine != theirs:
            raise ValueError(
                "checkpoint is for a different MAPPO (algo, config or sizes differ); "
                "build it with MAPPO.from_state_dict"
            )
        self.actor.load_state_dict(d["actor"])
        self.critic.load_state_dict(d["critic"])
        self.actor_optim.load_state_dict(d["actor_optim"])
        self.critic_optim.load_state_dict(d["critic_optim"])
        if self.value_norm is not None:
            self.value_norm.load_state_dict(d["value_norm"])
        self.rng.bit_generator.state = d["rng"]
        self.updates = d["updates"]

    @classmethod
    def from_state_dict(cls, d: dict) -> "MAPPO":
        learner = cls(d["agents"], d["obs_dim"], d["k_max"], MAPPOConfig(**settings.current_names(d["config"])))
        learner.load_state_dict(d)
        return learner
