"""Typed configuration of the hybrid MPO learner (paper Appendix B)."""
from __future__ import annotations

from dataclasses import dataclass, field

from fleet_ray.validation import require, require_positive, require_range


@dataclass
class MPOConfig:
    hidden_sizes: list[int] = field(default_factory=lambda: [256, 256, 256])
    actor_lr: float = 1e-4
    critic_lr: float = 5e-4
    dual_lr: float = 1e-2
    gamma: float = 0.99
    retrace_lambda: float = 1.0
    retrace_steps: int = 6
    batch_size: int = 3072  # transitions per batch (B)
    num_batches: int = 20  # batches per learner update (n)
    num_action_samples: int = 30  # M
    xi_continuous: float = 7e-2  # xi_c: E-step KL bound of the torque part (temperature eta_c)
    xi_discrete: float = 5e-2  # xi_d: E-step KL bound of the gear part (temperature eta_d)
    epsilon_mean: float = 0.1  # epsilon_mu
    epsilon_stddev: float = 0.001  # epsilon_sigma
    epsilon_discrete: float = 0.1  # epsilon_d
    # Gear E-step: "sampled" (the joint samples, paper/Neunert et al.) or "exact" (every gear action at the
    # target policy's mean torque; docs/learner.md, "The gear E-step").
    discrete_estep: str = "sampled"
    tau_critic: float = 0.01  # tau_c: target-critic Polyak rate per critic step
    tau_actor: float = 0.95  # tau_a: target-policy retention per policy step, rate 1 - tau_a (docs/learner.md)
    group_kl_discrete: float = 0.6  # lambda_d, paper Eq. (agent)
    group_kl_continuous: float = 0.8  # lambda_c, paper Eq. (agent)
    group_kl_tolerance_discrete: float = 0.05  # eps_g_d: free KL band of the gear part before lambda_d applies
    group_kl_tolerance_continuous: float = 0.05  # eps_g_mu: free KL band of the torque part before lambda_c applies
    # How the group KL enters the policy loss: "band" (lambda * max(0, KL - eps_g) per part) or "penalty"
    # (lambda_d KL_d + lambda_c times the mean part of the torque KL, always acting; the tolerances unused).
    group_kl_form: str = "band"
    # H: every policy KL bound (xi_c, xi_d, eps_mu, eps_sigma, eps_d) scaled by 1 / (1 + n / H) after n
    # policy steps (a two-timescale schedule; docs/learner.md, "Defaults and why"). 0 = constant bounds (the paper's).
    policy_step_halflife: float = 0.0
    # Trust region around the starting policy (docs/learner.md, "The anchor"): E KL(pi_0 || pi) per part.
    # 0 switches a part's bound off (the paper's plain MPO).
    anchor_kl_continuous: float = 0.001  # eps_ac: bound of the torque part
    anchor_kl_discrete: float = 0.3  # eps_ad: bound of the gear part
    # The anchor's centre: "start" (pi_0, the common starting policy) or "group" (the group policy the
    # vehicle is regularised towards, where it has one: a trust region that moves with the fleet; pi_0
    # until the first group policy arrives and for schemes without one).
    anchor_centre: str = "start"
    init_alpha_anchor: float = 1.0
    init_temperature: float = 1.0  # eta_c, eta_d at start
    init_alpha_mean: float = 1.0  # Lagrange multipliers at start (Acme defaults)
    init_alpha_stddev: float = 10.0
    init_alpha_discrete: float = 1.0
    bc_std: float = 0.1  # behaviour cloning: std the cloned Gaussian is fitted to (keeps exploration)
    bc_label_smoothing: float = 0.05  # behaviour cloning: gear labels smoothed (keeps exploration)
    bc_lr: float = 1e-3
    bc_class_weight_power: float = 0.25  # behaviour cloning: gear class weights frequency^-p (rare shifts count more)
    # Critic warm-up: critic-only (policy-evaluation) steps on the clone's own rollouts before any
    # vehicle starts learning; cached with the clone (docs/learner.md, "Critic warm-up"). 0 = off.
    bc_critic_steps: int = 3000
    # Critic warm-up: K critics warmed up on the same rollouts, the first regressed onto their mean (one
    # critic's gear-action gaps are mostly its optimisation noise; docs/learner.md, "Critic warm-up"). 1 = one.
    bc_critic_ensemble: int = 1
    replay_capacity: int = 300_000
    min_replay_size: int = 256
    grad_clip_norm: float = 40.0
    device: str = "cpu"
    # The M-sample target-critic pass (the dominant cost): its hidden layers in "bfloat16" (AMX / tensor
    # cores; the first layer, the last activation and the Q head stay float32), "float32", or "auto" =
    # bfloat16 where the hardware multiplies bf16 natively, else float32. float32 here, for tasks other than
    # the powertrain; the fleet's conf/agent/mpo.yaml sets auto (docs/learner.md, "Defaults and why").
    sample_eval_dtype: str = "float32"
    # ... and runs in chunks of at most this many (state, action) pairs (peak memory; docs/performance.md, "Memory").
    sample_eval_chunk_rows: int = 4096
    # With bf16 hidden layers, the sample passes' ELUs as one compiled kernel (exp in float32, not expm1).
    # Each process pays its compilation in CPU time and memory: off here, on in preset=paper, where it
    # pays back (docs/learner.md, "Defaults and why").
    fused_elu: bool = False
    torch_threads: int = 1

    def __post_init__(self) -> None:
        require(len(self.hidden_sizes) >= 1 and all(h > 0 for h in self.hidden_sizes),
                "agent.hidden_sizes", list(self.hidden_sizes), "a non-empty list of positive widths")
        for name in ("actor_lr", "critic_lr", "dual_lr", "xi_continuous", "xi_discrete", "epsilon_mean",
                     "epsilon_stddev", "epsilon_discrete", "init_temperature", "init_alpha_mean",
                     "init_alpha_stddev", "init_alpha_discrete", "bc_std", "bc_lr"):
            require_positive(f"agent.{name}", getattr(self, name))
        require_range("agent.gamma", self.gamma, 0.0, 1.0)
        require_range("agent.retrace_lambda", self.retrace_lambda, 0.0, 1.0)
        for name in ("retrace_steps", "batch_size", "num_batches", "num_action_samples", "replay_capacity",
                     "torch_threads", "sample_eval_chunk_rows"):
            require(getattr(self, name) >= 1, f"agent.{name}", getattr(self, name), "an integer >= 1")
        require_range("agent.tau_critic", self.tau_critic, 0.0, 1.0)
        require_range("agent.tau_actor", self.tau_actor, 0.0, 1.0)
        require(self.group_kl_discrete >= 0, "agent.group_kl_discrete", self.group_kl_discrete, ">= 0")
        require(self.group_kl_continuous >= 0, "agent.group_kl_continuous", self.group_kl_continuous, ">= 0")
        require(self.group_kl_tolerance_discrete >= 0, "agent.group_kl_tolerance_discrete",
                self.group_kl_tolerance_discrete, ">= 0")
        require(self.group_kl_tolerance_continuous >= 0, "agent.group_kl_tolerance_continuous",
                self.group_kl_tolerance_continuous, ">= 0")
        for name in ("anchor_kl_continuous", "anchor_kl_discrete"):
            require(getattr(self, name) >= 0, f"agent.{name}", getattr(self, name), "a KL bound >= 0 (0 = off)")
        require(self.policy_step_halflife >= 0, "agent.policy_step_halflife", self.policy_step_halflife,
                "a number of policy steps >= 0 (0 = constant bounds)")
        require_positive("agent.init_alpha_anchor", self.init_alpha_anchor)
        require(self.bc_critic_steps >= 0, "agent.bc_critic_steps", self.bc_critic_steps, "an integer >= 0")
        require(self.bc_critic_ensemble >= 1, "agent.bc_critic_ensemble", self.bc_critic_ensemble, "an integer >= 1")
        require_range("agent.bc_label_smoothing", self.bc_label_smoothing, 0.0, 1.0)
        require(self.min_replay_size >= self.retrace_steps, "agent.min_replay_size", self.min_replay_size,
                f">= retrace_steps ({self.retrace_steps})")
        require(self.batch_size >= self.retrace_steps, "agent.batch_size", self.batch_size,
                f">= retrace_steps ({self.retrace_steps})")
        require(self.group_kl_form in ("band", "penalty"), "agent.group_kl_form", self.group_kl_form,
                "'band' or 'penalty'")
        require(self.anchor_centre in ("start", "group"), "agent.anchor_centre", self.anchor_centre,
                "'start' or 'group'")
        require(self.discrete_estep in ("sampled", "exact"), "agent.discrete_estep", self.discrete_estep,
                "'sampled' or 'exact'")
        require(self.sample_eval_dtype in ("auto", "float32", "bfloat16"), "agent.sample_eval_dtype",
                self.sample_eval_dtype, "'auto', 'float32' or 'bfloat16'")
        require(self.device == "cpu" or self.device.startswith("cuda"), "agent.device", self.device,
                "'cpu' or 'cuda[:N]'")
