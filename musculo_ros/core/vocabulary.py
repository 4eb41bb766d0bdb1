"""
The diagnostic vocabulary every node speaks, free of ROS.

The levels of a ``diagnostic_msgs/DiagnosticStatus``, the words of the
``musculo_ros/stability`` status (the state of a run, what its settling
time is timed from, where the link rests, the exact verdict, the kind of
an equilibrium) and :func:`text`, which writes a status value. Each word
enum is a :class:`enum.StrEnum`: its value is the text the status and the
JSON outputs carry, so emit ``.value`` (or ``str()``) and compare members.
"""

import enum
import math

import numpy as np


class Level(enum.IntEnum):
    """diagnostic_msgs/DiagnosticStatus levels (the message's OK, WARN, ERROR, STALE bytes)."""

    OK = 0
    WARN = 1
    ERROR = 2
    STALE = 3


class RunState(enum.StrEnum):
    """The state of a run; its value is what ``/diagnostics`` says."""

    WAITING = 'waiting'
    CONVERGING = 'converging'
    CONVERGED = 'converged'
    DIVERGED = 'diverged'
    STALE = 'stale'


class SettlingFrom(enum.StrEnum):
    """What the settling time is timed from."""

    COMMAND = 'command'
    RELEASE = 'release'
    FIRST_SAMPLE = 'first joint state'
    AFTER_LOSS = 'first joint state after lost samples'


class RestingPlace(enum.StrEnum):
    """Where the link is: resting at theta_d, a limit, an equilibrium, elsewhere; or moving."""

    UNKNOWN = 'unknown'
    THETA_D = 'theta_d'
    JOINT_LIMIT = 'joint_limit'
    EQUILIBRIUM = 'equilibrium'
    ELSEWHERE = 'elsewhere'
    MOVING = 'moving'

    @property
    def phrase(self) -> str:
        """Say where the link is, in words: 'resting at a joint limit', 'still moving'."""
        return _RESTING_PHRASES[self]


# The values name the places in the status and the JSON; these say them in prose.
_RESTING_PHRASES = {RestingPlace.UNKNOWN: 'at an angle not known',
                    RestingPlace.THETA_D: 'resting at theta_d',
                    RestingPlace.JOINT_LIMIT: 'resting at a joint limit',
                    RestingPlace.EQUILIBRIUM: 'resting at another equilibrium',
                    RestingPlace.ELSEWHERE: 'resting away from any equilibrium',
                    RestingPlace.MOVING: 'still moving'}


class ExactVerdict(enum.StrEnum):
    """The exact local criterion at theta_d: the sign of P''(theta_d)."""

    ASYMPTOTICALLY_STABLE = 'asymptotically_stable'
    UNSTABLE = 'unstable'
    DEGENERATE = 'degenerate'


class EquilibriumKind(enum.StrEnum):
    """Where an equilibrium of eq:peq comes from."""

    INTERIOR = 'interior'        # <J(theta), F> = 0 inside the joint range
    JOINT_LIMIT = 'joint_limit'  # resting on the penalty just beyond a limit


def text(value: object) -> str:
    """Return a status value as text: none, true/false, nan, or 9 significant digits."""
    if value is None:
        return 'none'
    if isinstance(value, (bool, np.bool_)):
        return 'true' if value else 'false'
    if isinstance(value, float) and math.isnan(value):
        return 'nan'
    return f'{value:.9g}' if isinstance(value, float) else str(value)
