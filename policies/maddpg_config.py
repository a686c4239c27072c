"""The settings of HG-MADDPG and MADDPG (`MADDPGConfig`) and their validation.

Kept apart from the learner in `policies.maddpg` so that the settings, their defaults and the
checks run on construction read on their own; `policies.maddpg` re-exports `MADDPGConfig`.
"""

from __future__ import annotations

from dataclasses import dataclass

from . import settings


@dataclass
class MADDPGConfig:
    """Settings of HG-MADDPG and MADDPG: the paper's (SPEC §9–§10) first, then what SPEC leaves
    to us, then the research switches measured in docs/learning.md. Every research switch
    defaults to off (the paper's learner); the shipped checkpoints turn several on
    (`policies/recipes/shipped-*.toml`). Checkpoints store these fields by name."""

    # -- the paper's settings (SPEC §9–§10, paper §VI-A) --
    algo: str = "hg-maddpg"
    """'hg-maddpg' (diffusion actor) or 'maddpg' (MLP actor, tanh output)."""
    lr_actor: float = 1e-4
    """Actor learning rate (paper §VI-A: 10⁻⁴)."""
    lr_critic: float = 1e-4
    """Critic learning rate (paper §VI-A: 10⁻⁴)."""
    batch: int = 512
    """Mini-batch size (SPEC §10 default; the paper's sweep finds 300 best)."""
    gamma: float = 0.9
    """Discount γ_m (SPEC §9; `train` sets the scenario's)."""
    hidden: int = 256
    """Hidden units of the one hidden layer of actors and critics (SPEC §10)."""
    diffusion_steps: int = 5
    """T of the DDPM actor (SPEC §10 default 5)."""
    eps_start: float = 0.9
    """ε₀ of ε-greedy exploration (paper)."""
    eps_decay: float = 1e-4
    """Multiplicative decay of ε per stored world-slot transition (paper's rate)."""

    # -- what SPEC leaves to us: replay, targets, exploration floor, update schedule --
    eps_min: float = 0.05
    """Floor of ε (ours)."""
    tau: float = 0.01
    """Soft target update rate."""
    buffer: int = 100_000
    """Replay capacity in joint transitions."""
    per_alpha: float = 0.6
    """Priority exponent α of the prioritised replay."""
    per_beta: float = 0.4
    """Initial importance-weight exponent β, annealed to 1 over `per_beta_steps` updates."""
    per_beta_steps: int = 20_000
    """Updates over which β reaches 1."""
    grad_clip: float = 1.0
    """Max gradient norm of actors and critics."""
    updates_per_step: int = 4
    """Gradient updates per environment step (one slot in all worlds)."""
    warmup: int = 32
    """Joint transitions stored before the first update (batches draw with replacement)."""
    reward_scale: float = 150.0
    """Rewards are divided by this for learning (`train` sets V·τ of the scenario)."""
    reward_clip: float = 10.0
    """Scaled rewards are clipped below at −reward_clip; evaluation uses the true S22 cost."""
    critic_layers: int = 1
    """Hidden layers of each critic (SPEC §10: one; more is a documented, measured option)."""

    # -- research switches: networks (docs/learning.md) --
    actor_net: str = "mlp"
    """The actor's network: 'mlp' (SPEC §10–§11) or 'candidates' (ours): hg-maddpg's ε-network
    `nets.AgentCandidateNet`, maddpg's actor `nets.AgentCandidateActor`."""
    actor_shared: bool = False
    """One actor for every agent (ours, beyond the paper): weights shared across the U agents, so
    that with the 'candidates' network it serves any U and K_max; it then sees observations in
    fixed physical scales (`observation_scale`, set by `controller.policy.learners.make_maddpg`)."""
    candidate_hidden: int = 64
    """Hidden units per candidate (GER slot or airship) of the 'candidates' ε-network."""
    candidate_share: str = "pool"
    """Where 'candidates' takes the share from: 'pool', 'chosen' or 'scored' (`Diffusion(share_from=…)`;
    maddpg: 'pool' or 'scored')."""
    diffusion_predict: str = "epsilon"
    """What hg-maddpg's network outputs: 'epsilon' (SPEC §10) or 'x0' (ours; `Diffusion(predict=…)`)."""
    critic_input: str = "x0"
    """The critic sees the raw action 'x0' (S26) or the 'decision' it decodes to (ours, straight-through)."""
    decision_temperature: float = 0.2
    """Softmax temperature of the straight-through target gradient ('decision' critic only)."""

    # -- research switches: cloning and demonstrations (docs/learning.md) --
    bc_weight: float = 0.0
    """Weight of S37's denoising loss on replay actions with a positive one-step advantage; 0: off."""
    demo_weight: float = 0.0
    """Weight of the behaviour-cloning loss on demonstrations (DDPG from demonstrations); 0: off."""
    demo_loss: str = "denoise"
    """Cloning loss: 'denoise' (S37, or squared error for MLP) or 'decision' (`nets.decision_cloning_loss`)."""
    demo_local_margin: float = 0.0
    """'decision' loss: push ς of local demonstrations to at least 1 + this, not to 1; 0: off."""
    demo_q_filter: bool = True
    """Clone a demonstration only where the critic rates it above the actor's action (Nair et al. 2018)."""
    demo_pretrain: int = 0
    """Updates on the demonstrations alone before the first environment step (needs demos); 0: off."""
    demo_pretrain_lr: float = 1e-3
    """Actor learning rate of the `demo_pretrain` updates."""
    demo_scenarios: str = ""
    """Comma-separated scenarios (presets or files) whose demonstrations a shared actor also clones,
    in turn with the training scenario's (`train --demos`; ours, beyond the paper); "": none."""

    def __post_init__(self) -> None:
        for name, allowed in (
            ("algo", ("hg-maddpg", "maddpg")),
            ("actor_net", ("mlp", "candidates")),
            ("candidate_share", ("pool", "chosen", "scored")),
            ("diffusion_predict", ("epsilon", "x0")),
            ("critic_input", ("x0", "decision")),
            ("demo_loss", ("denoise", "decision")),
        ):
            if getattr(self, name) not in allowed:
                raise ValueError(f"{name} {getattr(self, name)!r}: expected " + " or ".join(map(repr, allowed)))
        settings.check(
            self,
            positive=(
                "lr_actor",
                "lr_critic",
                "batch",
                "hidden",
                "diffusion_steps",
                "tau",
                "buffer",
                "per_beta_steps",
                "grad_clip",
                "updates_per_step",
                "reward_scale",
                "reward_clip",
                "critic_layers",
                "candidate_hidden",
                "decision_temperature",
                "demo_pretrain_lr",
            ),
            nonneg=("warmup", "per_alpha", "bc_weight", "demo_weight", "demo_local_margin", "demo_pretrain"),
            unit=("gamma", "eps_start", "eps_decay", "eps_min", "per_beta"),
        )
        if self.algo != "hg-maddpg":
            if self.diffusion_predict != "epsilon":
                raise ValueError(f"diffusion_predict {self.diffusion_predict!r} is a setting of hg-maddpg's ε-network")
            if self.candidate_share == "chosen":
                raise ValueError("candidate_share 'chosen' reads x_t, a setting of hg-maddpg's ε-network")
            if self.actor_net == "mlp" and self.candidate_share != "pool":
                raise ValueError(f"candidate_share {self.candidate_share!r} needs actor_net 'candidates'")
        if self.demo_scenarios and not self.actor_shared:
            raise ValueError("demo_scenarios needs actor_shared (an actor that serves other scenarios)")
        if self.actor_shared and self.actor_net != "candidates":
            raise ValueError("actor_shared needs actor_net 'candidates' (the MLP's input size is one scenario's)")
