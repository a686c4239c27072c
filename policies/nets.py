"""Per-agent networks evaluated for all agents in one batched call.

Every layer holds stacked parameters (A, in, out) for A agents, so a forward
pass over all agents is one `torch.baddbmm` per layer, never a Python loop
over agents. Inputs and outputs carry the agent axis first: (A, B, features).
"""

from __future__ import annotations

import contextlib
import math

import torch
from torch import nn


class AgentLinear(nn.Module):
    """A linear layer per agent: x (A, B, in) → (A, B, out)."""

    def __init__(self, agents: int, fan_in: int, fan_out: int, gain: float | None = None):
        super().__init__()
        self.weight = nn.Parameter(torch.empty(agents, fan_in, fan_out))
        self.bias = nn.Parameter(torch.zeros(agents, 1, fan_out))
        for a in range(agents):
            if gain is None:  # PyTorch's nn.Linear default
                nn.init.kaiming_uniform_(self.weight.data[a].T, a=math.sqrt(5))
                bound = 1.0 / math.sqrt(fan_in)
                nn.init.uniform_(self.bias.data[a], -bound, bound)
            else:  # orthogonal initialisation (MAPPO)
                nn.init.orthogonal_(self.weight.data[a].T, gain=gain)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.baddbmm(self.bias, x, self.weight)


class AgentMLP(nn.Module):
    """input → hidden (× layers) → output per agent, ReLU between (SPEC §10: one 256-unit layer)."""

    def __init__(
        self,
        agents: int,
        fan_in: int,
        fan_out: int,
        hidden: int = 256,
        layers: int = 1,
        orthogonal: bool = False,
        out_gain: float = 0.01,
    ):
        super().__init__()
        gain = math.sqrt(2) if orthogonal else None
        sizes = [fan_in] + [hidden] * layers
        self.hidden = nn.ModuleList(AgentLinear(agents, a, b, gain) for a, b in zip(sizes, sizes[1:]))
        self.out = AgentLinear(agents, sizes[-1], fan_out, out_gain if orthogonal else None)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        for layer in self.hidden:
            x = torch.relu(layer(x))
        return self.out(x)

    def forward_split(self, fixed: torch.Tensor, varying: torch.Tensor) -> torch.Tensor:
        """`forward(cat([fixed, varying], -1))` with the first layer split along its input, so
        that autograd differentiates through the `varying` columns only (an actor step needs the
        critic's gradient for the actions, not for the observations)."""
        first = self.hidden[0]
        k = fixed.shape[-1]
        x = torch.baddbmm(first.bias, fixed, first.weight[:, :k]).baddbmm_(varying, first.weight[:, k:])
        x = torch.relu(x)
        for layer in self.hidden[1:]:
            x = torch.relu(layer(x))
        return self.out(x)


def valid_candidates(obs: torch.Tensor, layout: tuple[int, int, int], k_max: int) -> torch.Tensor:
    """(…, K_max + 1) bool from observations (…, N) with the S25 layout (own features, features
    per GER slot, index of the validity flag among them): the valid GER slots, then the airship
    (always valid), as `controller.decision.observation.candidate_mask` gives them."""
    own, per_ger, valid_at = layout
    flags = obs[..., own + valid_at : own + per_ger * k_max : per_ger] > 0.5
    return torch.cat([flags, torch.ones(obs.shape[:-1] + (1,), dtype=torch.bool)], dim=-1)


def candidate_features(obs: torch.Tensor, layout: tuple[int, int, int], k_max: int) -> torch.Tensor:
    """Each candidate's own view (…, K_max + 1, own + per-GER + 1) from observations (…, N):
    [own features, that GER slot's features (zeros for the airship), is-airship]."""
    own, per_ger, _ = layout
    lead = obs.shape[:-1]
    c = k_max + 1
    gers = obs[..., own : own + per_ger * k_max].reshape(lead + (k_max, per_ger))
    gers = torch.cat([gers, obs.new_zeros(lead + (1, per_ger))], dim=-2)
    is_air = obs.new_zeros(c, 1)
    is_air[k_max] = 1.0
    return torch.cat([obs[..., None, :own].expand(lead + (c, own)), gers, is_air.expand(lead + (c, 1))], dim=-1)


def choice_weights(scores: torch.Tensor, valid: torch.Tensor, temperature: float = 0.2) -> torch.Tensor:
    """softmax(scores / temperature) over the valid candidates (…, C); invalid ones get 0."""
    return torch.softmax(scores.masked_fill(~valid, -1e9) / temperature, dim=-1)


def decision_cloning_loss(
    x0: torch.Tensor,
    target: torch.Tensor,
    share: torch.Tensor,
    valid: torch.Tensor,
    temperature: float = 0.2,
    share_weight: float = 10.0,
    local_margin: float = 0.0,
) -> torch.Tensor:
    """Per-sample loss (…) of an actor's x₀ (…, K_max + 2) against demonstrated decisions, read
    the way S26 decodes x₀: cross-entropy of the valid scores / `temperature` on the target
    where the demonstration offloads (ς < 1; the target is moot when ς = 1), plus
    `share_weight` × the squared error of ς = (x₀[last] + 1)/2, plus the squared excess of x₀
    beyond [−1, 1]. Give it x₀ before the final clip: the clip cuts the gradient of exactly the
    entries that must move back (a share stuck above 1, a wrong score stuck at 1), and the
    excess term keeps the scores where decoding (which clips first) still ranks them. Ours
    (docs/learning.md): for cloning through the sampler, where S37 regresses the noise.

    `local_margin` > 0: where the demonstration processes locally (ς = 1), the share is only
    pushed up to 1 + `local_margin` (a one-sided squared hinge, no excess term on it) instead
    of to exactly 1. Decoding clips ς, so everything from 1 up is local, while ς = 0.99 flies
    to whichever target scores highest, which the loss leaves untrained there."""
    logits = (x0[..., :-1] / temperature).masked_fill(~valid, -1e9)  # finite: 0 × CE stays 0
    ce = nn.functional.cross_entropy(logits.flatten(0, -2), target.flatten(), reduction="none")
    offload = share < 0.999
    pred = (x0[..., -1] + 1.0) / 2.0
    share_err = (pred - share.to(x0.dtype)).pow(2)
    excess = (x0.abs() - 1.0).clamp(min=0.0).pow(2)
    score_excess, share_excess = excess[..., :-1].sum(dim=-1), excess[..., -1]
    if local_margin > 0:
        share_err = torch.where(offload, share_err, (1.0 + local_margin - pred).clamp(min=0.0).pow(2))
        share_excess = share_excess * offload
    return ce.reshape(target.shape) * offload + share_weight * share_err + score_excess + share_excess


class AgentCandidateNet(nn.Module):
    """A per-candidate (permutation-equivariant) network per agent, for choosing one of C.

    Every candidate c (a GER slot or the airship) gets the same two layers on its own features
    z_c, the second also seeing a max-pool over the agent's valid candidates; each candidate
    gives one output (its score), the pool of the second layer one more (the share):
        h_c = relu(W₁ z_c),  g_c = relu(W₂ [h_c, max_valid h]),  out = [w_s·g_c …, w_ς·max_valid g].
    Shapes: z (A, B, C, in), valid (B, C) or (A, B, C) bool → (A, B, C + 1).
    """

    def __init__(self, agents: int, fan_in: int, hidden: int = 128):
        super().__init__()
        self.first = AgentLinear(agents, fan_in, hidden)
        self.second = AgentLinear(agents, 2 * hidden, hidden)
        self.out = AgentLinear(agents, hidden, 2)

    @staticmethod
    def _pool(h: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        return h.masked_fill(~valid[..., None], float("-inf")).amax(dim=2)

    def first_part(self, lead: torch.Tensor) -> torch.Tensor:
        """W₁'s product with the leading columns of every z_c, plus W₁'s bias: (A, B, C, hidden)
        from lead (A, B, C, L). `forward(rest, …, lead=first_part(lead))` is then
        `forward(cat([lead, rest], -1), …)`, so that inputs which stay the same over several
        calls (a DDPM chain's observation) pass through W₁ once."""
        a, b, c, n = lead.shape
        return torch.baddbmm(self.first.bias, lead.reshape(a, b * c, n), self.first.weight[:, :n]).reshape(a, b, c, -1)

    def forward(
        self,
        z: torch.Tensor,
        valid: torch.Tensor,
        chosen: torch.Tensor | str | None = None,
        lead: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """`chosen` (A, B, C), weights summing to 1 over the candidates: the share becomes
        Σ_c chosen_c · w_ς·g_c, the share of the candidate being chosen, in place of the pool's.
        `chosen="scores"` takes the weights from this call's own scores (`choice_weights`).
        `lead`: `first_part` of z's leading columns, z then holding only the rest.

        W₂'s product is split along its input, W₂[h_c, p] = W₂ʰ h_c + W₂ᵖ p: the pool's half
        is computed once per row instead of once per candidate (the same sums, regrouped)."""
        a, b, c, n = z.shape
        valid = valid.expand(a, b, c)
        flat = z.reshape(a, b * c, n)
        if lead is None:
            h = self.first(flat)
        else:
            h = torch.baddbmm(lead.reshape(a, b * c, -1), flat, self.first.weight[:, -n:])
        hidden = h.shape[-1]
        h = torch.relu(h)
        w2 = self.second.weight  # (A, 2·hidden, hidden): rows for h_c, then for the pool
        pooled = torch.baddbmm(self.second.bias, self._pool(h.reshape(a, b, c, hidden), valid), w2[:, hidden:])
        g = torch.relu(torch.bmm(h, w2[:, :hidden]).reshape(a, b, c, hidden) + pooled[:, :, None])
        per = self.out(g.reshape(a, b * c, -1)).reshape(a, b, c, 2)
        if chosen is None:
            share = self.out(self._pool(g, valid))[..., 1:]  # (A, B, 1)
        else:
            if isinstance(chosen, str):
                chosen = choice_weights(per[..., 0], valid)
            share = (chosen * per[..., 1]).sum(dim=-1, keepdim=True)
        return torch.cat([per[..., 0], share], dim=-1)


class AgentCandidateActor(nn.Module):
    """MADDPG's per-candidate actor (ours): `AgentCandidateNet` on each candidate's own view,
    pre-tanh x₀ (A, B, K_max + 2) from observations (A, B, N) of any K_max. The share is the
    pooled one (`share_from="pool"`) or that of the candidate its own scores point to
    (`"scored"`), the deterministic counterparts of the DDPM actor's."""

    def __init__(self, agents: int, layout: tuple[int, int, int], hidden: int = 128, share_from: str = "pool"):
        super().__init__()
        if share_from not in ("pool", "scored"):
            raise ValueError(f"share_from {share_from!r}: expected 'pool' or 'scored' for a deterministic actor")
        self.layout, self.share_from = layout, share_from
        own, per_ger, _ = layout
        self.net = AgentCandidateNet(agents, own + per_ger + 1, hidden)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        own, per_ger, _ = self.layout
        k = (obs.shape[-1] - own) // per_ger
        valid = valid_candidates(obs, self.layout, k)
        return self.net(
            candidate_features(obs, self.layout, k), valid, "scores" if self.share_from == "scored" else None
        )


@contextlib.contextmanager
def frozen(module: nn.Module):
    """Autograd skips the module's parameter gradients inside the block (they are not wanted)."""
    params = [p for p in module.parameters() if p.requires_grad]
    for p in params:
        p.requires_grad_(False)
    try:
        yield module
    finally:
        for p in params:
            p.requires_grad_(True)


def timestep_embedding(t: torch.Tensor, dim: int) -> torch.Tensor:
    """Sinusoidal embedding of integer diffusion steps t (B,) → (B, dim)."""
    half = dim // 2
    freq = torch.exp(-math.log(10_000.0) * torch.arange(half, dtype=torch.float32) / half)
    angle = t.float()[:, None] * freq[None]
    return torch.cat([angle.sin(), angle.cos()], dim=-1)


def soft_update(target: nn.Module, source: nn.Module, tau: float) -> None:
    """θ' ← τ θ + (1 − τ) θ'."""
    with torch.no_grad():
        for t, s in zip(target.parameters(), source.parameters()):
            t.lerp_(s, tau)
