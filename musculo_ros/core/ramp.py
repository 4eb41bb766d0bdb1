"""The commander's setpoint schedule: a step, or a linear blend between setpoints."""

import numpy as np


class Ramp:
    """
    Linear blend from one setpoint to the next over ``duration`` seconds (0: a step).

    The blend starts one ``lead`` before the first ``at(t)`` (under
    ``use_sim_time`` the clock reads zero until the first /clock message),
    so that a ramp up from a limp rig never publishes a zero tension.
    """

    def __init__(self, start, target, duration, lead=0.0):
        self.start, self.target = np.asarray(start, float), np.asarray(target, float)
        self.t_start, self.duration, self.lead = None, duration, lead

    def at(self, t):
        if self.t_start is None:
            self.t_start = t - self.lead
        if self.duration <= 0.0:
            return self.target
        share = min(max((t - self.t_start) / self.duration, 0.0), 1.0)
        return (1.0 - share) * self.start + share * self.target
