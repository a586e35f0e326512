"""The value-based fail-safe (paper Sec. 3.3) and the alternatives it is compared with.

While the policy runs, keep a running mean V̄ of the value of the visited states; when the current
state's value drops below κ·V̄ (κ = 0.6) the humanoid is about to become unstable: reset it to the state
regressor's estimate for that frame (keeping its position and heading).

Every visited state's value enters V̄ before the comparison, the ones that trigger a reset included, as in
the authors' released evaluation (``value_stat.push(value)`` then ``value < 0.6 * value_stat.mean``). An
earlier version of this module kept reset states out of V̄; that makes V̄ a ratchet: values below κ·V̄ never
lower it, so on a take whose values settle below the first frames' (a new subject) it resets every few
frames (the stage-4 policy, cross-subject: 121 resets that way, 94 this way; docs/estimation.md).
"""

from __future__ import annotations

from dataclasses import dataclass

MODES = ("value", "none", "fallen")


@dataclass
class FailSafe:
    """``mode``: ``"value"`` (the paper's), ``"none"`` (never reset) or ``"fallen"`` (reset once fallen)."""

    mode: str = "value"
    kappa: float = 0.6
    mean_value: float = 0.0
    count: int = 0
    resets: int = 0

    def __post_init__(self):
        if self.mode not in MODES:
            raise ValueError(f"fail-safe mode must be one of {MODES}, got {self.mode!r}")

    def should_reset(self, value: float, fallen: bool = False) -> bool:
        """Decide for the current state, whose value first enters V̄ (the first state never resets)."""
        self.count += 1
        self.mean_value += (value - self.mean_value) / self.count
        if self.mode == "none":
            reset = False
        elif self.mode == "fallen":
            reset = bool(fallen)
        else:
            reset = self.count > 1 and value < self.kappa * self.mean_value
        self.resets += reset
        return reset
