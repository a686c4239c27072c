"""HG-MADDPG (diffusion actor, SPEC §10) and MADDPG (MLP actor with tanh, SPEC §11).

Both share per-agent centralised critics Q_u(O, A), target networks with soft
updates, prioritised replay by |TD error| with importance weights, ε-greedy
exploration and gradient clipping. All U agents' actors and critics run in
one batched call (stacked per-agent weights, `policies.nets`). Arrays cross
this module's boundary as numpy (W, U, …); inside, tensors are (U, B, …).
"""

from __future__ import annotations

import copy
from dataclasses import asdict

import numpy as np
import torch
from torch import nn

from .diffusion import Diffusion
from .maddpg_config import MADDPGConfig
from .nets import AgentCandidateActor, AgentMLP, decision_cloning_loss, frozen, soft_update, valid_candidates
from .replay import PrioritizedReplay


class MADDPG(nn.Module):
    """U actors and U centralised critics, updated together."""

    def __init__(
        self,
        agents: int,
        obs_dim: int,
        act_dim: int,
        config: MADDPGConfig,
        seed: int = 0,
        layout: tuple[int, int, int] | None = None,
    ):
        """`layout`: the S25 observation layout (own features, features per GER slot, index of
        the validity flag among them), needed by `actor_net='candidates'` and by
        `critic_input='decision'` (to decode x₀ as S26 does)."""
        super().__init__()
        if layout is None and (
            config.critic_input == "decision" or config.demo_loss == "decision" or config.actor_net == "candidates"
        ):
            raise ValueError("critic_input/demo_loss 'decision' and actor_net 'candidates' need the observation layout")
        self.layout = layout
        torch.manual_seed(seed)
        self.agents, self.obs_dim, self.act_dim, self.config = agents, obs_dim, act_dim, config
        self.algo = config.algo
        per_candidate = config.actor_net == "candidates"
        actors = 1 if config.actor_shared else agents
        if config.algo == "hg-maddpg":
            self.actor = Diffusion(
                actors,
                obs_dim,
                act_dim,
                config.diffusion_steps,
                config.candidate_hidden if per_candidate else config.hidden,
                candidates=layout if per_candidate else None,
                share_from=config.candidate_share,
                predict=config.diffusion_predict,
            )
        elif per_candidate:
            self.actor = AgentCandidateActor(actors, layout, config.candidate_hidden, config.candidate_share)
        else:
            self.actor = AgentMLP(agents, obs_dim, act_dim, config.hidden)
        self.obs_scale: torch.Tensor | None = None
        """Per-feature factors (N,) applied to the actor's observations (shared actors only)."""
        joint = agents * (obs_dim + act_dim)
        self.critic = AgentMLP(agents, joint, 1, config.hidden, layers=config.critic_layers)
        self.actor_target = copy.deepcopy(self.actor).requires_grad_(False)
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=config.lr_actor)
        self.critic_opt = torch.optim.Adam(self.critic.parameters(), lr=config.lr_critic)
        self.replay = PrioritizedReplay(
            config.buffer,
            {
                "obs": (agents, obs_dim),
                "act": (agents, act_dim),
                "rew": (agents,),
                "next_obs": (agents, obs_dim),
                "done": (),
            },
            alpha=config.per_alpha,
            seed=seed,
        )
        self.gen = torch.Generator().manual_seed(seed)
        self.rng = np.random.default_rng(seed)
        self.transitions = 0
        self.updates = 0
        self.demos: dict[str, np.ndarray] | None = None  # obs (N, U, obs), act (N, U, act)
        self.fleet_demos: dict[str, dict[str, np.ndarray]] = {}
        """Demonstrations of other scenarios (a shared actor's): name → obs, act, scale."""

    def add_demos(
        self, obs: np.ndarray, act: np.ndarray, source: str | None = None, scale: np.ndarray | None = None
    ) -> None:
        """Keep demonstration pairs (W, U, …) for the behaviour-cloning term. `source` names
        another scenario (a shared actor only; its observations have their own U, K_max and
        `scale`): such sets are cloned in turn with this one, never seen by the critic."""
        o, a = np.asarray(obs, np.float32), np.asarray(act, np.float32)
        if source is not None and not self.config.actor_shared:
            raise ValueError("demonstrations of other scenarios need actor_shared")
        held = self.demos if source is None else self.fleet_demos.get(source)
        if held is not None:
            o, a = np.concatenate([held["obs"], o]), np.concatenate([held["act"], a])
        if source is None:
            self.demos = {"obs": o, "act": a}
        else:
            self.fleet_demos[source] = {"obs": o, "act": a, "scale": np.asarray(scale, np.float32)}

    def _demo_loss(self, q_filter: bool) -> tuple[torch.Tensor, float]:
        """The behaviour-cloning term on a batch of demonstrations, and the share of it kept.
        With demonstrations of other scenarios the sets take turns, one per update; the
        Q-filter applies to this scenario's only (the critic is this scenario's)."""
        c = self.config
        turn = self.updates % (1 + len(self.fleet_demos))
        held, scale = self.demos, self.obs_scale
        if turn:
            held = self.fleet_demos[sorted(self.fleet_demos)[turn - 1]]
            scale, q_filter = torch.from_numpy(held["scale"]), False
        n, agents = held["obs"].shape[:2]
        # as many agent-decisions per batch as this scenario's: fewer joint rows of a larger fleet
        idx = self.rng.integers(0, n, max(1, round(c.batch * self.agents / agents)))
        obs_j = torch.from_numpy(held["obs"][idx])  # (B, U, N): every agent's, for the critic
        act_j = torch.from_numpy(held["act"][idx])
        obs, act = obs_j.transpose(0, 1), act_j.transpose(0, 1)  # (U, B, …)
        weight = None
        if q_filter:
            with torch.no_grad():
                eye = torch.eye(self.agents)[:, None, :, None]
                own = self.policy(self.actor, obs)
                with_own = act_j[None] * (1 - eye) + own[:, :, None, :] * eye  # (U, B, U, A)
                q_demo = self.critic(self._joint(obs_j, act_j))[..., 0]  # (U, B)
                q_own = self.critic(self._joint(obs_j, with_own))[..., 0]
                weight = (q_demo > q_own).float()
        kept = 1.0 if weight is None else weight.mean().item()
        if c.demo_loss == "decision":
            valid = valid_candidates(obs, self.layout, act.shape[-1] - 2)
            x0 = self.actor_x0(self.actor, obs, clip=False, scale=scale)
            err = decision_cloning_loss(
                x0, act[..., :-1].argmax(dim=-1), (act[..., -1] + 1.0) / 2.0, valid, local_margin=c.demo_local_margin
            )
            return (err if weight is None else err * weight).mean(), kept
        if turn or c.actor_shared:
            raise ValueError("a shared actor clones with demo_loss 'decision'")
        if isinstance(self.actor, Diffusion):
            return self.actor.loss(act, obs, weight=weight, generator=self.gen), kept
        err = (torch.tanh(self.actor(obs)) - act).pow(2).mean(dim=-1)
        return (err if weight is None else err * weight).mean(), kept

    def _decision(self, act: torch.Tensor, obs: torch.Tensor) -> torch.Tensor:
        """What the critic sees of actions (…, A) taken on observations (…, N).

        'x0': the actions themselves. 'decision': the S26 decoding re-encoded — +1 at the
        arg-max valid score, −1 elsewhere, the share unchanged — with the gradient of a
        softmax over the valid scores passed straight through to the scores.
        """
        if self.config.critic_input == "x0":
            return act
        scores, share = act[..., :-1], act[..., -1:]
        valid = valid_candidates(obs, self.layout, self.act_dim - 2)
        scores = scores.masked_fill(~valid, -1e4)
        hard = nn.functional.one_hot(scores.argmax(dim=-1), scores.shape[-1]).to(act.dtype)
        if act.requires_grad:
            soft = torch.softmax(scores / self.config.decision_temperature, dim=-1)
            hard = hard + soft - soft.detach()
        return torch.cat([2.0 * hard - 1.0, share], dim=-1)

    # -- acting ---------------------------------------------------------------------
    def policy(self, actor: nn.Module, obs: torch.Tensor) -> torch.Tensor:
        """x₀ (U, B, act) from observations (U, B, obs): the DDPM chain or tanh(MLP)."""
        return self.actor_x0(actor, obs)

    def actor_x0(
        self,
        actor: nn.Module,
        obs: torch.Tensor,
        clip: bool = True,
        scale: torch.Tensor | None = None,
        noiseless: bool = False,
    ) -> torch.Tensor:
        """x₀ (U, B, K_max + 2) from observations (U, B, N). A shared actor sees them times
        `scale` (this scenario's `obs_scale` unless given) with the agents folded into the
        batch, so U and K_max are any. `clip=False`: the DDPM chain's end before S10's clip;
        `noiseless`: the chain with its draws set to zero (`Diffusion.sample_without_noise`,
        a diagnostic, not S10's sampler)."""
        shared = self.config.actor_shared
        if shared:
            scale = self.obs_scale if scale is None else scale
            u, b, n = obs.shape
            obs = (obs if scale is None else obs * scale).reshape(1, u * b, n)
        if not isinstance(actor, Diffusion):
            x = torch.tanh(actor(obs))
        else:
            x = actor.sample_without_noise(obs) if noiseless else actor.sample(obs, self.gen, clip=clip)
        return x.reshape(u, b, -1) if shared else x

    @property
    def epsilon(self) -> float:
        c = self.config
        return max(c.eps_min, c.eps_start * (1.0 - c.eps_decay) ** self.transitions)

    @torch.no_grad()
    def act(self, obs: np.ndarray, explore: bool) -> np.ndarray:
        """Actions x₀ (W, U, act) for observations (W, U, obs); ε-greedy when exploring."""
        o = torch.from_numpy(np.ascontiguousarray(obs.transpose(1, 0, 2), dtype=np.float32))
        x = self.policy(self.actor, o).numpy().transpose(1, 0, 2)
        if explore:
            random = self.rng.random(x.shape[:2]) < self.epsilon
            x = np.where(random[..., None], self.rng.uniform(-1, 1, x.shape), x)
        return x.astype(np.float32)

    def store(self, obs, act, rew, next_obs, done: bool) -> None:
        """Add one slot of all worlds: obs (W, U, N), act (W, U, A), rew (W, U)."""
        c = self.config
        r = np.maximum(rew / c.reward_scale, -c.reward_clip)
        w = obs.shape[0]
        self.replay.add(obs=obs, act=act, rew=r, next_obs=next_obs, done=np.full(w, float(done), dtype=np.float32))
        self.transitions += w

    # -- learning -------------------------------------------------------------------
    def _joint(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        """Critic input (U, B, U·(N + A)) from (B, U, N) observations and (…, B, U, A) actions."""
        return torch.cat(self._joint_parts(obs, act), dim=-1)

    def _joint_parts(self, obs: torch.Tensor, act: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """`_joint`'s observation columns (U, B, U·N) and action columns (U, B, U·A)."""
        b = obs.shape[0]
        flat_obs = obs.reshape(b, -1).expand(self.agents, b, -1)
        act = self._decision(act, obs)
        flat_act = act.reshape(act.shape[:-2] + (-1,))
        if flat_act.dim() == 2:
            flat_act = flat_act.expand(self.agents, b, -1)
        return flat_obs, flat_act

    def pretrain(self, report=None, every: int = 100) -> dict[str, float]:
        """`demo_pretrain` updates on the demonstrations (the replay holds only theirs yet):
        critic steps as in training, actor steps on the behaviour-cloning term alone.
        `report(done, losses)` is called every `every` updates."""
        c = self.config
        if self.demos is None:
            raise ValueError("demo_pretrain needs demonstrations (--demos)")
        for group in self.actor_opt.param_groups:
            group["lr"] = c.demo_pretrain_lr
        losses: dict[str, float] = {}
        for done in range(1, c.demo_pretrain + 1):
            losses = self.update(clone_only=True)
            if report is not None and (done % every == 0 or done == c.demo_pretrain):
                report(done, losses)
        for group in self.actor_opt.param_groups:
            group["lr"] = c.lr_actor
        self.actor_target.load_state_dict(self.actor.state_dict())
        return losses

    def update(self, clone_only: bool = False) -> dict[str, float]:
        """One critic and one actor step on a prioritised batch (S38–S39). `clone_only`: the
        actor's step follows the behaviour-cloning term alone (`pretrain`)."""
        c = self.config
        beta = min(1.0, c.per_beta + (1.0 - c.per_beta) * self.updates / c.per_beta_steps)
        idx, batch, weight = self.replay.sample(c.batch, beta)
        t = {k: torch.from_numpy(v) for k, v in batch.items()}
        w = torch.from_numpy(weight)
        obs, act, next_obs = t["obs"], t["act"], t["next_obs"]  # (B, U, …)

        with torch.no_grad():
            next_act = self.policy(self.actor_target, next_obs.transpose(0, 1))  # (U, B, A)
            q_next = self.critic_target(self._joint(next_obs, next_act.transpose(0, 1)))[..., 0]
            y = t["rew"].T + c.gamma * (1.0 - t["done"])[None] * q_next  # (U, B)
        q = self.critic(self._joint(obs, act))[..., 0]
        td = q - y
        critic_loss = (w[None] * td.pow(2)).mean(dim=1).sum()
        self.critic_opt.zero_grad()
        critic_loss.backward()
        nn.utils.clip_grad_norm_(self.critic.parameters(), c.grad_clip)
        self.critic_opt.step()
        self.replay.update(idx, td.detach().abs().mean(dim=0).numpy())

        if clone_only:
            demo, demo_kept = self._demo_loss(q_filter=False)
            self._actor_step(demo)
            return {
                "losses/critic": critic_loss.item(),
                "losses/demo": demo.item(),
                "charts/demo_kept": demo_kept,
                "charts/q_mean": q.detach().mean().item(),
            }

        # Agent u's critic sees its own action from the actor, the others' from replay.
        own = self.policy(self.actor, obs.transpose(0, 1))  # (U, B, A)
        eye = torch.eye(self.agents)[:, None, :, None]  # (U, 1, U, 1)
        joint_act = act[None] * (1 - eye) + own[:, :, None, :] * eye  # (U, B, U, A)
        with frozen(self.critic):  # the gradient for the actions only, not the critic's weights
            q_own = self.critic.forward_split(*self._joint_parts(obs, joint_act))[..., 0]  # (U, B)
        actor_loss = -q_own.mean(dim=1).sum()
        bc = torch.zeros(())
        if c.bc_weight > 0 and isinstance(self.actor, Diffusion):
            # S37 on high-value replay actions: those whose TD target beats the
            # critic's value of the actor's own action (a positive advantage).
            better = (y > q_own.detach()).float()
            bc = self.actor.loss(act.transpose(0, 1), obs.transpose(0, 1), weight=better, generator=self.gen)
        demo, demo_kept = torch.zeros(()), 0.0
        if c.demo_weight > 0 and self.demos is not None:
            demo, demo_kept = self._demo_loss(q_filter=c.demo_q_filter)
        self._actor_step(actor_loss + c.bc_weight * bc + c.demo_weight * demo)
        return {
            "losses/critic": critic_loss.item(),
            "losses/actor": actor_loss.item(),
            "losses/denoise": bc.item(),
            "losses/demo": demo.item(),
            "charts/demo_kept": demo_kept,
            "charts/q_mean": q.detach().mean().item(),
            "charts/epsilon": self.epsilon,
        }

    def _actor_step(self, loss: torch.Tensor) -> None:
        """The actor's step on `loss`, then both soft target updates and the update count."""
        c = self.config
        self.actor_opt.zero_grad()
        loss.backward()
        nn.utils.clip_grad_norm_(self.actor.parameters(), c.grad_clip)
        self.actor_opt.step()
        soft_update(self.critic_target, self.critic, c.tau)
        soft_update(self.actor_target, self.actor, c.tau)
        self.updates += 1

    def ready(self) -> bool:
        return len(self.replay) >= self.config.warmup

    # -- checkpoints ------------------------------------------------------------------
    def state_dict_full(self, with_replay: bool) -> dict:
        out = {
            "config": asdict(self.config),
            "shape": {"agents": self.agents, "obs_dim": self.obs_dim, "act_dim": self.act_dim},
            "nets": self.state_dict(),
            "counters": {"transitions": self.transitions, "updates": self.updates},
        }
        if with_replay:
            out["optim"] = {"actor": self.actor_opt.state_dict(), "critic": self.critic_opt.state_dict()}
            out["replay"] = self.replay.state_dict()
            out["rng"] = {"numpy": self.rng.bit_generator.state, "torch": self.gen.get_state()}
            # as tensors: checkpoints load with weights_only, which refuses numpy arrays
            if self.demos is not None:
                out["demos"] = _tensors(self.demos)
            if self.fleet_demos:
                out["fleet_demos"] = {k: _tensors(v) for k, v in self.fleet_demos.items()}
        return out

    def load_actor(self, state: dict) -> None:
        """The actor's networks alone from `state_dict_full`'s output: a shared actor trained on
        another scenario (its critic, sized for that scenario's U and K_max, is not needed to act)."""
        nets = state["nets"]
        self.actor.load_state_dict({k.removeprefix("actor."): v for k, v in nets.items() if k.startswith("actor.")})
        self.actor_target.load_state_dict(self.actor.state_dict())

    def load_state_dict_full(self, state: dict) -> None:
        self.load_state_dict(state["nets"])
        self.transitions = int(state["counters"]["transitions"])
        self.updates = int(state["counters"]["updates"])
        if "optim" in state:
            self.actor_opt.load_state_dict(state["optim"]["actor"])
            self.critic_opt.load_state_dict(state["optim"]["critic"])
            self.replay.load_state_dict(state["replay"])
            self.rng.bit_generator.state = state["rng"]["numpy"]
            self.gen.set_state(state["rng"]["torch"])
            self.demos = _arrays(state["demos"]) if state.get("demos") is not None else None
            self.fleet_demos = {k: _arrays(v) for k, v in state.get("fleet_demos", {}).items()}


def _tensors(arrays: dict[str, np.ndarray]) -> dict[str, torch.Tensor]:
    return {k: torch.from_numpy(np.asarray(v)) for k, v in arrays.items()}


def _arrays(tensors: dict) -> dict[str, np.ndarray]:
    return {k: v.numpy() if isinstance(v, torch.Tensor) else np.asarray(v) for k, v in tensors.items()}
