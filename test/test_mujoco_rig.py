"""The MuJoCo model of the rig against the package's model of it."""

import mujoco
from musculo_ros.core.dynamics import PenalisedRig, penalty_torque
from musculo_ros.core.errors import InvalidParameter
from musculo_ros.core.stability import analyse
from musculo_ros.peers import mujoco_rig
import numpy as np
import pytest

CASES = ['paper_sim_stable', 'paper_sim_unstable', 'paper_rig_stable']


def _at(model, theta, omega=0.0, tensions=(0.0, 0.0)):
    """Return an MjData on the constraint at (theta, omega), forward-computed."""
    data = mujoco.MjData(model)
    data.qpos[:] = mujoco_rig.joint_positions(theta)
    data.qvel[:] = mujoco_rig.joint_velocities(omega)
    data.ctrl[:] = mujoco_rig.controls(tensions)
    mujoco.mj_forward(model, data)
    return data


def _tendon_moments(model, data):
    """Return d(tendon length)/d(qpos) as a dense (tendons, dofs) array."""
    moment = np.zeros((model.ntendon, model.nv))
    if mujoco.mj_isSparse(model):
        mujoco.mju_sparse2dense(moment, data.ten_J, model.ten_J_rownnz, model.ten_J_rowadr,
                                model.ten_J_colind)
    else:
        moment[:] = data.ten_J.reshape(model.ntendon, model.nv)
    return moment


@pytest.mark.parametrize('case', CASES)
def test_tendon_lengths_and_moments_are_the_models(paper_config, case):
    config = paper_config(case)
    model = mujoco_rig.rig_model(config.geometry, config.dynamics, 1e-3)
    theta = np.linspace(-np.pi / 4, np.pi - 0.1, 41)
    lengths, arms = [], []
    for angle in theta:
        data = _at(model, angle)
        lengths.append(data.ten_length.copy())
        moment = _tendon_moments(model, data)
        # Along the constraint phi = theta / 2: dq/dtheta = dq/dtheta|phi + dq/dphi / 2.
        arms.append(moment[:, 1] + moment[:, 0] / 2.0)
    # MuJoCo's tendon geometry (site positions, in C) and the model's closed form
    # (NumPy, whose sine may be a SIMD library's): equal to rounding, relative to size.
    expected_lengths = config.geometry.muscle_lengths(theta)
    expected_arms = config.geometry.moment_arms(theta)
    assert np.allclose(lengths, expected_lengths, rtol=0,
                       atol=1e-12 * np.abs(expected_lengths).max())
    assert np.allclose(arms, expected_arms, rtol=0, atol=1e-12 * np.abs(expected_arms).max())


def test_the_inertia_along_the_constraint_is_the_papers(paper_config):
    config = paper_config('paper_sim_stable')
    for share in (0.1, 0.5, 2.0):
        model = mujoco_rig.rig_model(config.geometry, config.dynamics, 1e-3,
                                     virtual_inertia_share=share)
        data = _at(model, 0.2)
        mass = np.zeros((model.nv, model.nv))
        mujoco.mj_fullM(model, data, mass)
        direction = mujoco_rig.joint_velocities(1.0)  # (1/2, 1): d(phi, theta)/dtheta
        assert direction @ mass @ direction == pytest.approx(config.dynamics.inertia, rel=1e-12)


def test_the_limit_actuators_are_the_penalty_of_eq_peq(paper_config):
    config = paper_config('paper_sim_stable')
    dynamics = config.dynamics
    model = mujoco_rig.rig_model(config.geometry, dynamics, 1e-3)
    theta = np.array([dynamics.theta_min - 0.02, dynamics.theta_min, 0.3, dynamics.theta_max,
                      dynamics.theta_max + 0.05])
    forces = np.array([_at(model, angle).actuator_force[2:].sum() for angle in theta])
    # The penalty sits on the left of eq:peq: the generalised force is its negative.
    assert np.allclose(forces, -penalty_torque(dynamics, theta), rtol=1e-12, atol=1e-12)
    assert forces[0] > 0 and forces[-1] < 0 and np.all(forces[1:4] == 0)


def test_a_trajectory_into_the_limit_follows_the_reference(paper_config):
    config = paper_config('paper_sim_unstable')
    tensions = analyse(config, with_stable_set=False).tensions
    dynamics = config.dynamics
    # RK4 loses its order at the kink of the penalty: a small step (5000 of them).
    theta0, omega0, t_end, step = dynamics.theta_max - 0.05, 2.0, 0.5, 1e-4
    model = mujoco_rig.rig_model(config.geometry, dynamics, step, 'RK4')
    data = _at(model, theta0, omega0, tensions)
    deepest = theta0
    for _ in range(round(t_end / step)):
        mujoco.mj_step(model, data)
        deepest = max(deepest, data.qpos[1])
    rig = PenalisedRig(config.geometry, dynamics, theta0, omega0)
    rig.set_tensions(tensions)
    theta, omega = rig.advance(t_end)
    assert deepest > dynamics.theta_max + 1e-3  # it went into the penalty
    assert data.qpos[1] == pytest.approx(theta, abs=2e-6)
    assert data.qvel[1] == pytest.approx(omega, abs=1e-5)
    assert abs(data.qpos[0] - data.qpos[1] / 2) < 1e-6  # the soft equality held


@pytest.mark.parametrize('arguments, parameter', [
    ({'timestep': 0.0}, 'timestep'),
    ({'timestep': float('nan')}, 'timestep'),
    ({'integrator': 'RK45'}, 'integrator'),
    ({'virtual_inertia_share': 4.0}, 'virtual_inertia_share'),
])
def test_bad_settings_name_the_parameter(paper_config, arguments, parameter):
    config = paper_config('paper_sim_stable')
    settings = {'timestep': 1e-3, **arguments}
    with pytest.raises(InvalidParameter) as error:
        mujoco_rig.rig_mjcf(config.geometry, config.dynamics, **settings)
    assert error.value.parameter == parameter
