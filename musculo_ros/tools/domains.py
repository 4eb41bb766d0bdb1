"""
A DDS domain of one's own on this machine, for the demo and the tests.

Two runs in one ``ROS_DOMAIN_ID`` hear each other's nodes: a second
simulated rig on ``/joint_states``, a second ``/clock``. Drawing the domain
at random leaves that to chance (about 1 % for two runs, far more for a
soak beside a test run beside a benchmark); :func:`claim_domain` instead
takes a domain that no other run on the machine holds, with an advisory
lock (``flock``) on a file per domain, held until the process ends.
Processes the claimant starts inherit ``ROS_DOMAIN_ID`` and need no lock.
"""

import fcntl
import os
import random

# The domains handed out: 0 is every ROS user's default, above 101 the ports
# of some domains collide with the ephemeral range.
DOMAINS = range(1, 101)
_held = []  # the open lock files: a lock lasts as long as its file is open
# Not TMPDIR: the soak gives every run a TMPDIR of its own.
LOCK_DIR = '/tmp'


def lock_path(domain):
    """Return the lock file of ``domain``."""
    return os.path.join(LOCK_DIR, f'musculo_ros-domain-{domain}.lock')


def claim_domain(rng=None):
    """
    Return a domain in :data:`DOMAINS` that no other claimant holds, and hold it.

    Raises RuntimeError if all are held.
    """
    rng = rng or random.SystemRandom()
    for domain in rng.sample(list(DOMAINS), len(DOMAINS)):
        stream = open(lock_path(domain), 'a')
        try:
            fcntl.flock(stream, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            stream.close()
            continue
        _held.append((domain, stream))
        return domain
    raise RuntimeError(f'every DDS domain in {DOMAINS.start}-{DOMAINS.stop - 1} is held '
                       'by another run on this machine')


def release(domain):
    """Give back ``domain``, claimed by this process."""
    for entry in [entry for entry in _held if entry[0] == domain]:
        _held.remove(entry)
        entry[1].close()


def holds(domain):
    """Return whether some process holds ``domain`` (tries to take it, and gives it back)."""
    with open(lock_path(domain), 'a') as stream:
        try:
            fcntl.flock(stream, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            return True
        fcntl.flock(stream, fcntl.LOCK_UN)
        return False
