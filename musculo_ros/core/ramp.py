"""The commander's setpoint schedule: a step, or a linear blend between setpoints."""

import numpy as np
import numpy.typing as npt


class Ramp:
    """
    Linear blend from one setpoint to the next over ``duration`` seconds (0: a step).

    The blend starts one ``lead`` before the first ``at(t)`` (under
    ``use_sim_time`` the clock reads zero until the first /clock message),
    so that a ramp up from a limp rig never publishes a zero tension.
    """

    def __init__(self, start: npt.ArrayLike, target: npt.ArrayLike, duration: float,
                 lead: float = 0.0) -> None:
        self.start, self.target = np.asarray(start, float), np.asarray(target, float)
        self.t_start: float | None = None
        self.duration, self.lead = duration, lead

    def at(self, t: float) -> npt.NDArray[np.float64]:
        if self.t_start is None:
            self.t_start = t - self.lead
        if self.duration <= 0.0:
            return self.target
        share = min(max((t - self.t_start) / self.duration, 0.0), 1.0)
        return (1.0 - share) * self.start + share * self.target
