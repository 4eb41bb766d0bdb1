"""Claimed DDS domains: no two runs on the machine hold the same one."""

import random
import subprocess
import sys

from musculo_ros.tools import domains

# Claim a domain in another process and report it, holding it until stdin closes.
HOLDER = """
import sys
from musculo_ros.tools.domains import claim_domain
print(claim_domain(), flush=True)
sys.stdin.read()
"""


def test_a_domain_held_elsewhere_is_never_handed_out():
    holder = subprocess.Popen([sys.executable, '-c', HOLDER], stdin=subprocess.PIPE,
                              stdout=subprocess.PIPE, text=True, cwd='/')
    try:
        held = int(holder.stdout.readline())
        assert held in domains.DOMAINS and domains.holds(held)
        # Whatever the order of trying, the held domain is skipped.
        for seed in range(10):
            mine = domains.claim_domain(random.Random(seed))
            try:
                assert mine != held and domains.holds(mine)
            finally:
                domains.release(mine)
    finally:
        holder.stdin.close()
        holder.wait(30)


def test_a_released_domain_is_free_again():
    mine = domains.claim_domain()
    assert domains.holds(mine)
    domains.release(mine)
    assert not domains.holds(mine)
