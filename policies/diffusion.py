"""The conditional DDPM actor of SPEC §10 (paper S34–S37; Ho et al. 2020).

One `Diffusion` module owns the noise schedule as buffers and the ε-network
ε_θ(x_t, g = o_u, t) for every agent at once (stacked per-agent weights). The
sampler is plain and differentiable, so the actor can be trained by
backpropagating the critic through all T denoising steps; clipping to [−1, 1]
happens out of place at the end.
"""

from __future__ import annotations

import torch
from torch import nn

from .nets import AgentCandidateNet, AgentMLP, candidate_features, choice_weights, timestep_embedding, valid_candidates

TIME_DIM = 16


def vp_beta_schedule(steps: int, b_min: float = 0.1, b_max: float = 10.0) -> torch.Tensor:
    """Variance-preserving schedule for few steps (Song et al. 2021; as in Diffusion-QL).

    β_t = 1 − exp(−b_min/T − (b_max − b_min)(2t − 1)/(2T²)), t = 1…T.
    """
    t = torch.arange(1, steps + 1, dtype=torch.float64)
    alpha = torch.exp(-b_min / steps - 0.5 * (b_max - b_min) * (2 * t - 1) / steps**2)
    return (1 - alpha).float()


def linear_beta_schedule(steps: int, b_start: float = 1e-4, b_end: float = 2e-2) -> torch.Tensor:
    return torch.linspace(b_start, b_end, steps)


class Diffusion(nn.Module):
    """x₀ ∈ [−1, 1]^act_dim sampled from p_θ(x₀ | o) for A agents in one call.

    Shapes: observations (A, B, obs_dim), actions (A, B, act_dim).
    """

    def __init__(
        self,
        agents: int,
        obs_dim: int,
        act_dim: int,
        steps: int = 5,
        hidden: int = 256,
        schedule: str = "vp",
        candidates: tuple[int, int, int] | None = None,
        share_from: str = "pool",
        predict: str = "epsilon",
    ):
        """`candidates` = (own features, features per GER slot, index of the validity flag among
        them) of the S25 layout selects a per-candidate ε-network (`AgentCandidateNet`, ours)
        in place of SPEC §10's one-hidden-layer MLP: x₀'s K_max + 1 scores are the candidates'
        outputs, its share the pooled one (`share_from="pool"`) or that of the candidate x_t's
        scores point to (`"chosen"`: weights `choice_weights` of x_t's scores) or that of the
        candidate the network's own scores point to (`"scored"`, meant for `predict="x0"`, where
        those scores are x̂₀'s and the last step's decision).

        `predict="x0"` (ours) has the network output x̂₀ and forms ε_θ = (x_t − √ᾱ_t x̂₀)/√(1 − ᾱ_t)
        from it, the x₀-parameterisation of the same ε_θ: the last reverse step then returns x̂₀
        itself, so the chain can make a decision that does not depend on its noise."""
        super().__init__()
        if share_from not in ("pool", "chosen", "scored"):
            raise ValueError(f"share_from {share_from!r}: expected 'pool', 'chosen' or 'scored'")
        if predict not in ("epsilon", "x0"):
            raise ValueError(f"predict {predict!r}: expected 'epsilon' or 'x0'")
        self.candidates, self.share_from, self.predict = candidates, share_from, predict
        self.agents, self.obs_dim, self.act_dim, self.steps = agents, obs_dim, act_dim, steps
        betas = vp_beta_schedule(steps) if schedule == "vp" else linear_beta_schedule(steps)
        alphas = 1.0 - betas
        alphas_cumprod = torch.cumprod(alphas, dim=0)
        self.register_buffer("betas", betas)
        self.register_buffer("alphas", alphas)
        self.register_buffer("alphas_cumprod", alphas_cumprod)
        self.register_buffer("sqrt_alphas_cumprod", alphas_cumprod.sqrt())
        self.register_buffer("sqrt_one_minus_alphas_cumprod", (1.0 - alphas_cumprod).sqrt())
        if candidates is None:
            self.eps_net = AgentMLP(agents, act_dim + obs_dim + TIME_DIM, act_dim, hidden)
        else:
            own, per_ger, _ = candidates
            if own + per_ger * (act_dim - 2) != obs_dim:
                raise ValueError(f"candidates {candidates}: do not match obs {obs_dim}, act {act_dim}")
            # z_c = [own, GER c (zeros for the airship), is-airship, x_t[c], x_t[ς], emb(t)]
            self.eps_net = AgentCandidateNet(agents, own + per_ger + 3 + TIME_DIM, hidden)
        # The reverse step's coefficients as plain floats: indexing buffers costs more
        # than the arithmetic at acting batch sizes.
        self._c_x = (1.0 / alphas.sqrt()).tolist()
        self._c_eps = (betas / (1.0 - alphas_cumprod).sqrt() / alphas.sqrt()).tolist()
        self._sigma = betas.sqrt().tolist()
        self.register_buffer("time_table", timestep_embedding(torch.arange(steps), TIME_DIM), persistent=False)
        # the same coefficients as (T, 1, 1, 1) columns for the no-grad chain; σ = 0 at the last step
        self.register_buffer("_sigma_col", torch.tensor([0.0] + self._sigma[1:])[:, None, None, None], persistent=False)
        self.register_buffer("_c_eps_col", torch.tensor(self._c_eps)[:, None, None, None], persistent=False)

    def action_dim(self, obs: torch.Tensor) -> int:
        """x₀'s size for observations (…, N): fixed for SPEC's MLP, K_max + 2 of these observations
        for the per-candidate network (which serves any K_max and, with one shared agent, any U)."""
        if self.candidates is None:
            return self.act_dim
        own, per_ger, _ = self.candidates
        return (obs.shape[-1] - own) // per_ger + 2

    def epsilon(self, x_t: torch.Tensor, obs: torch.Tensor, t: torch.Tensor | int) -> torch.Tensor:
        """ε_θ(x_t, o, t); t (B,) integer steps in 0…T−1, or one int for the whole batch
        (step index t ↔ the paper's t + 1)."""
        if self.candidates is not None:
            return self._candidate_epsilon(x_t, self._candidate_conditioning(obs), t)
        emb = self.time_table[t]
        emb = emb.expand(x_t.shape[0], x_t.shape[1], -1) if emb.dim() == 1 else emb.expand(x_t.shape[0], -1, -1)
        return self._as_epsilon(self.eps_net(torch.cat([x_t, obs, emb], dim=-1)), x_t, t)

    def _as_epsilon(self, out: torch.Tensor, x_t: torch.Tensor, t: torch.Tensor | int) -> torch.Tensor:
        """ε_θ from the network's output: the output itself, or from x̂₀ for `predict="x0"`."""
        if self.predict == "epsilon":
            return out
        if isinstance(t, int):
            a, s = self.sqrt_alphas_cumprod[t], self.sqrt_one_minus_alphas_cumprod[t]
        else:
            a, s = self.sqrt_alphas_cumprod[t][None, :, None], self.sqrt_one_minus_alphas_cumprod[t][None, :, None]
        return (x_t - a * out) / s

    def _candidate_conditioning(self, obs: torch.Tensor):
        """What the per-candidate network's steps share: W₁ applied to every candidate's view
        of the observation (`AgentCandidateNet.first_part`), and the valid candidates."""
        own, per_ger, _ = self.candidates
        k = (obs.shape[-1] - own) // per_ger  # any K_max: the network's weights do not depend on it
        return (
            self.eps_net.first_part(candidate_features(obs, self.candidates, k)),
            valid_candidates(obs, self.candidates, k),
        )

    def _candidate_epsilon(self, x_t: torch.Tensor, cond, t: torch.Tensor | int) -> torch.Tensor:
        lead, valid = cond
        a, b, c, _ = lead.shape
        emb = self.time_table[t]
        emb = emb.expand(a, b, -1) if emb.dim() == 1 else emb.expand(a, -1, -1)
        # z_c = [own, GER c, is-airship | x_t[c], x_t[ς], emb(t)], the part before | in `lead`
        rest = torch.cat(
            [x_t[..., :c, None], x_t[..., None, c:].expand(a, b, c, 1), emb[:, :, None].expand(a, b, c, -1)], dim=-1
        )
        chosen = {"pool": None, "scored": "scores"}.get(self.share_from)
        if self.share_from == "chosen":
            chosen = choice_weights(x_t[..., :c], valid)
        return self._as_epsilon(self.eps_net(rest, valid, chosen, lead=lead), x_t, t)

    def q_sample(self, x0: torch.Tensor, t: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
        """Forward noising: x_t = √ᾱ_t x₀ + √(1 − ᾱ_t) ε."""
        return (
            self.sqrt_alphas_cumprod[t][None, :, None] * x0
            + self.sqrt_one_minus_alphas_cumprod[t][None, :, None] * noise
        )

    def p_sample(self, x_t, obs, t: int, noise: torch.Tensor | None) -> torch.Tensor:
        """One reverse step: x_{t−1} = (x_t − β_t/√(1−ᾱ_t) ε_θ)/√α_t + √β_t z (z = 0 at the last)."""
        return self._reverse(x_t, self.epsilon(x_t, obs, t), t, noise)

    def _reverse(self, x_t, eps, t: int, noise: torch.Tensor | None) -> torch.Tensor:
        """The reverse step's update from ε_θ's output (no noise at t = 0)."""
        mean = self._c_x[t] * x_t - self._c_eps[t] * eps
        if t == 0 or noise is None:
            return mean
        return mean + self._sigma[t] * noise

    def _conditioning(self, obs: torch.Tensor):
        """The part of ε_θ's first layer that does not change along the chain, computed once:
        W_o·o + b for the observation, and W_e·emb(t) for every step. A reverse step then only
        adds W_x·x_t; the arithmetic is `epsilon`'s, regrouped (equal up to float rounding).
        For the per-candidate network: `_candidate_conditioning`."""
        if self.candidates is not None:
            return self._candidate_conditioning(obs)
        if self.predict != "epsilon":  # `_epsilon_step` calls `epsilon`
            return obs
        first = self.eps_net.hidden[0]
        a, n = self.act_dim, obs.shape[-1]
        w = first.weight  # (U, A + N + TIME_DIM, H), input order [x_t, o, emb] as in `epsilon`
        h_obs = torch.baddbmm(first.bias, obs, w[:, a : a + n])  # (U, B, H)
        h_time = torch.matmul(self.time_table, w[:, a + n :])  # (U, T, H)
        return w[:, :a], h_obs, h_time

    def _epsilon_step(self, x_t: torch.Tensor, cond, t: int) -> torch.Tensor:
        """ε_θ(x_t, o, t) from `_conditioning(o)`."""
        if self.candidates is not None:
            return self._candidate_epsilon(x_t, cond, t)
        if self.predict != "epsilon":
            return self.epsilon(x_t, cond, t)
        w_x, h_obs, h_time = cond
        h = torch.relu(torch.baddbmm(h_obs + h_time[:, t : t + 1], x_t, w_x))
        for layer in self.eps_net.hidden[1:]:
            h = torch.relu(layer(h))
        return self.eps_net.out(h)

    def sample(self, obs: torch.Tensor, generator: torch.Generator | None = None, clip: bool = True) -> torch.Tensor:
        """x_T ~ N(0, I), T reverse steps, then clip to [−1, 1] (out of place). Differentiable.
        `clip=False` returns the chain's end unclipped (for losses whose gradient the clip
        would cut where x₀ leaves [−1, 1])."""
        shape = (obs.shape[0], obs.shape[1], self.action_dim(obs))
        noise = torch.randn((self.steps,) + shape, generator=generator, device=obs.device)
        cond = self._conditioning(obs)
        if not torch.is_grad_enabled() and clip:  # acting: the same chain with fewer, in-place ops
            return self._sample_no_grad(cond, noise)
        x = noise[0]  # x_T; noise[t] for t ≥ 1 is the z of step t
        for t in reversed(range(self.steps)):
            x = self._reverse(x, self._epsilon_step(x, cond, t), t, noise[t])
        return torch.clamp(x, -1.0, 1.0) if clip else x

    def sample_without_noise(self, obs: torch.Tensor) -> torch.Tensor:
        """The chain with every draw set to zero: x_T = 0 and no noise added (a deterministic
        variant of S10's sampler, measured in docs/learning.md; not the default)."""
        x = obs.new_zeros((obs.shape[0], obs.shape[1], self.action_dim(obs)))
        for t in reversed(range(self.steps)):
            x = self.p_sample(x, obs, t, None)
        return torch.clamp(x, -1.0, 1.0)

    def _sample_no_grad(self, cond, noise: torch.Tensor) -> torch.Tensor:
        """`sample` without autograd, the same arithmetic regrouped into four ops per step:

        h = relu(W_x·x_t + [W_o·o + b + W_e·emb(t)]),
        x_{t−1} = c_x x_t − c_ε (W_out·h) + [σ_t z_t − c_ε b_out],

        the bracketed terms computed for every step before the chain starts.
        """
        if self.candidates is not None or self.predict != "epsilon" or len(self.eps_net.hidden) != 1:  # step by step
            x = noise[0].clone()
            for t in reversed(range(self.steps)):
                eps = self._epsilon_step(x, cond, t)
                x.mul_(self._c_x[t]).sub_(eps, alpha=self._c_eps[t])
                if t > 0:
                    x.add_(noise[t], alpha=self._sigma[t])
            return x.clamp_(-1.0, 1.0)
        w_x, h_obs, h_time = cond
        out = self.eps_net.out
        first_bias = h_obs[:, None] + h_time[:, :, None]  # (U, T, B, H)
        step_bias = self._sigma_col * noise - self._c_eps_col * out.bias[None]  # (T, U, B, A); x_T gets σ = 0
        x = noise[0]
        for t in reversed(range(self.steps)):
            h = torch.baddbmm(first_bias[:, t], x, w_x).relu_()
            x = torch.baddbmm(x, h, out.weight, beta=self._c_x[t], alpha=-self._c_eps[t]).add_(step_bias[t])
        return x.clamp_(-1.0, 1.0)

    def loss(
        self,
        x0: torch.Tensor,
        obs: torch.Tensor,
        weight: torch.Tensor | None = None,
        generator: torch.Generator | None = None,
    ) -> torch.Tensor:
        """S37 denoising loss ‖ε − ε_θ(√ᾱ_t x₀ + √(1−ᾱ_t) ε, o, t)‖², t uniform per sample."""
        b = x0.shape[1]
        t = torch.randint(0, self.steps, (b,), generator=generator, device=x0.device)
        noise = torch.randn(x0.shape, generator=generator, device=x0.device)
        err = (self.epsilon(self.q_sample(x0, t, noise), obs, t) - noise).pow(2).mean(dim=-1)
        if weight is not None:
            err = err * weight
        return err.mean()

    def extra_repr(self) -> str:
        return f"agents={self.agents}, steps={self.steps}, obs={self.obs_dim}, act={self.act_dim}"
