"""The ament linters, as ``colcon test`` runs them for a ROS package."""

from ament_flake8.main import main_with_errors
from ament_pep257.main import main as pep257_main
from conftest import REPO
import pytest

CHECKED = [str(REPO / name)
           for name in ('musculo_ros', 'test', 'launch', 'bench', 'scripts', 'setup.py')
           if (REPO / name).exists()]


@pytest.mark.flake8
@pytest.mark.linter
def test_flake8():
    rc, errors = main_with_errors(argv=CHECKED)
    assert rc == 0, f'Found {len(errors)} code style errors / warnings:\n' + '\n'.join(errors)


@pytest.mark.linter
@pytest.mark.pep257
def test_pep257():
    rc = pep257_main(argv=CHECKED)
    assert rc == 0, 'Found code style errors / warnings'
