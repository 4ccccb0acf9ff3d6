"""Typed configuration of the group-policy regression (paper Section 3.2, Appendix B)."""
from __future__ import annotations

from dataclasses import dataclass

from fleet_ray.validation import require, require_positive


@dataclass
class SharingConfig:
    beta: float = 0.8  # advantage temperature, paper Eq. (advantage)
    regression_iterations: int = 300
    group_lr: float = 5e-4
    states_per_agent: int = 3072  # B states each vehicle sends
    num_action_samples: int = 30  # M actions for V_i(s), paper Eq. (value)
    minibatch_size: int = 0  # 0: every iteration uses the whole pooled batch
    device: str = "cpu"
    torch_threads: int = 1

    def __post_init__(self) -> None:
        require_positive("sharing.beta", self.beta)
        require_positive("sharing.group_lr", self.group_lr)
        for name in ("regression_iterations", "states_per_agent", "num_action_samples", "torch_threads"):
            require(getattr(self, name) >= 1, f"sharing.{name}", getattr(self, name), "an integer >= 1")
        require(self.minibatch_size >= 0, "sharing.minibatch_size", self.minibatch_size, "an integer >= 0")
