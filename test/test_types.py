"""The type hints, checked by mypy as ``colcon test`` runs the ament linters."""

import subprocess
import sys

from conftest import REPO
import pytest

# The modules whose public functions carry full type hints, checked with the
# settings of setup.cfg's [mypy]; what they import from the package is
# followed silently until it joins this list.
TYPED_MODULES = (
    'musculo_ros/bag/format.py',
    'musculo_ros/bag/reader.py',
    'musculo_ros/bag/synthetic.py',
    'musculo_ros/bag/writer.py',
    'musculo_ros/can/bus.py',
    'musculo_ros/can/cia406.py',
    'musculo_ros/can/link.py',
    'musculo_ros/can/protocols.py',
    'musculo_ros/can/sim_encoder.py',
    'musculo_ros/core/basin.py',
    'musculo_ros/core/basin_rules.py',
    'musculo_ros/core/batch.py',
    'musculo_ros/core/config.py',
    'musculo_ros/core/design_map.py',
    'musculo_ros/core/design_space.py',
    'musculo_ros/core/dynamics.py',
    'musculo_ros/core/encoder.py',
    'musculo_ros/core/errors.py',
    'musculo_ros/core/fit.py',
    'musculo_ros/core/integration.py',
    'musculo_ros/core/joint_state_bytes.py',
    'musculo_ros/core/model.py',
    'musculo_ros/core/node_parameters.py',
    'musculo_ros/core/observation.py',
    'musculo_ros/core/onset.py',
    'musculo_ros/core/penalty_limit.py',
    'musculo_ros/core/ramp.py',
    'musculo_ros/core/recorded_run.py',
    'musculo_ros/core/recording.py',
    'musculo_ros/core/rig_description.py',
    'musculo_ros/core/rig_layout.py',
    'musculo_ros/core/rig_scene.py',
    'musculo_ros/core/sim_schedule.py',
    'musculo_ros/core/step_measures.py',
    'musculo_ros/core/vocabulary.py',
    'musculo_ros/core/wire.py',
    'musculo_ros/peers/mujoco_rig.py',
)


def mypy(*paths):
    """Run mypy with the package's settings on ``paths``; return (exit status, its lines)."""
    done = subprocess.run([sys.executable, '-m', 'mypy', '--config-file',
                           str(REPO / 'setup.cfg'), *map(str, paths)],
                          cwd=REPO, capture_output=True, text=True, timeout=600)
    return done.returncode, (done.stdout + done.stderr).strip()


@pytest.mark.linter
def test_the_typed_modules_type_check():
    status, lines = mypy(*TYPED_MODULES)
    assert status == 0, f'mypy found type errors:\n{lines}'


@pytest.mark.linter
def test_the_settings_refuse_a_function_without_hints(tmp_path):
    # The check above is only as strict as setup.cfg: an unannotated
    # function and a wrong return type must each be an error under it.
    module = tmp_path / 'untyped.py'
    module.write_text('def half(x):\n    return x / 2\n\n\n'
                      'def name() -> int:\n    return "theta"\n')
    status, lines = mypy(module)
    assert status == 1, lines
    assert 'untyped.py:1: error: Function is missing a type annotation' in lines
    assert 'untyped.py:6: error: Incompatible return value type' in lines
