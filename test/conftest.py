"""Shared fixtures: paper cases, the install tree, DDS isolation for node tests."""

import os
import pathlib
import random

import pytest

REPO = pathlib.Path(__file__).resolve().parent.parent
PAPER_CASES = ('paper_sim_stable', 'paper_sim_unstable', 'paper_rig_stable', 'paper_rig_unstable')


def pytest_configure(config):
    # Every run talks DDS on loopback only, in a domain of its own, so that
    # parallel runs (and other developers' runs) never see each other.
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    if 'MUSCULO_ROS_TEST_DOMAIN' in os.environ:
        os.environ['ROS_DOMAIN_ID'] = os.environ['MUSCULO_ROS_TEST_DOMAIN']
    else:
        os.environ['ROS_DOMAIN_ID'] = str(random.SystemRandom().randint(1, 100))


@pytest.fixture(scope='session')
def config_dir():
    return REPO / 'config'


@pytest.fixture(scope='session')
def paper_config(config_dir):
    from musculo_ros.config import config_from_file

    def load(case):
        return config_from_file(str(config_dir / f'{case}.yaml'))
    return load


def executable(name):
    """Resolve an executable of the package exactly as ``ros2 run musculo_ros NAME`` does."""
    from ament_index_python.packages import get_package_prefix
    path = pathlib.Path(get_package_prefix('musculo_ros')) / 'lib' / 'musculo_ros' / name
    assert path.is_file(), f'{path} is not installed'
    assert os.access(path, os.X_OK), f'{path} is not executable'
    return str(path)
