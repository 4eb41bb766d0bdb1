"""
The package's integrators against MuJoCo and scipy, at equal accuracy.

    python bench/bench_mujoco.py [--sample 4] [--results bench/results.json]

Run inside the install tree. Three parts, all on the stable simulation
case (``config/paper_sim_stable.yaml``) under the commanded tensions:

- **Grid against MuJoCo**: bench_batch's grid (200 x 200 initial states,
  theta over the joint range, omega in [-5, 5] rad/s, 10 s each). The rig
  as a MuJoCo model (:mod:`musculo_ros.peers.mujoco_rig`: hinge, virtual
  link at theta/2 by a joint equality, routing points as sites, spatial
  tendons, the penalty of eq:peq as clamped affine actuators), RK4 and
  implicitfast, run with ``mujoco.rollout`` on two threads. For each
  integrator: the largest of :data:`STEPS` whose states stay within
  1e-5 rad of the reference on a sample of the grid (its four corners, the
  fastest starts at the joint limits, and a random draw), timed on that
  sample and scaled to the grid (said so in the output), against
  :func:`~musculo_ros.core.batch.integrate_many` timed on the whole grid at
  its loosest rtol of equal accuracy. Two accuracy criteria, both reported:
  the end state at 10 s (bench_batch's), and the states at every one of
  :data:`CHECKPOINTS` (0.05 s ... 10 s). Every trajectory of this stable
  case ends at theta_d, which forgets the errors made on the way: the end
  state alone is a weak test, the checkpoints a fair one.
- **One trajectory** (the paper's fig:sim1, theta(0) = pi/18, at rest):
  :class:`~musculo_ros.core.dynamics.PenalisedRig` (what sim_rig runs) and
  ``integrate_many`` with N = 1 against scipy's LSODA and Radau, each at the
  loosest rtol whose states at the checkpoints are within 1e-5 rad of the
  reference; best of :data:`REPEATS`.
- **Reference**: :class:`~musculo_ros.core.dynamics.PenalisedRig`, DOP853 at
  rtol 1e-12 (atol 1e-14), restarted at every joint-limit crossing so that
  no step straddles the kink of the penalty.

Also measured: the soft equality's own model error (the largest
``|phi - theta/2|`` over every step, and the error of MuJoCo's default
equality settings, solref 0.02 s, solimp 0.9 0.95, at the same step).
Writes section ``mujoco`` of the results file, with the machine and the date.
"""

import argparse
import math
import os
import time

from bench_batch import _case, ACCURACY, BATCH_RTOLS, OMEGA_MAX, T_END
from machine import (load_average, machine_info, other_cpu_seconds, process_cpu_seconds,
                     utc_now)
import mujoco
from mujoco import rollout
from musculo_ros.core.batch import integrate_many
from musculo_ros.core.dynamics import acceleration, PenalisedRig
from musculo_ros.peers import mujoco_rig
import numpy as np
from results import check_source_tree, DEFAULT_PATH, write_section
from scipy.integrate import solve_ivp

GRID = 200
CHECKPOINTS = (0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0)  # s; the last is T_END
STEPS = (1e-2, 5e-3, 2.5e-3, 1e-3, 5e-4, 2.5e-4, 1e-4, 2e-5, 1e-5)  # s, each divides 0.05 s
INTEGRATORS = ('RK4', 'implicitfast')
THREADS = 2
CHUNK_STEPS = 2000  # rollout steps per call: its state output holds every step
REPEATS = 5
SCIPY_RTOLS = (1e-3, 1e-4, 1e-5, 1e-6, 1e-7, 1e-8, 1e-9, 1e-10, 1e-11)
SAMPLE_SEED = 11  # bench_batch's
# MuJoCo's defaults for an equality: solref (timeconst 0.02 s, dampratio 1), solimp.
DEFAULT_EQUALITY = {'equality_timeconst': 0.02, 'equality_solimp': (0.9, 0.95, 0.001, 0.5, 2.0)}


def _reference(config, tensions, theta0, omega0):
    """Return theta (rad) at the checkpoints, shape (N, checkpoints), by PenalisedRig."""
    rows = []
    for theta, omega in zip(theta0, omega0):
        rig = PenalisedRig(config.geometry, config.dynamics, theta, omega, rtol=1e-12,
                           atol=1e-14)
        rig.set_tensions(tensions)
        rows.append([rig.advance(t)[0] for t in CHECKPOINTS])
    return np.array(rows)


def _errors(theta, reference):
    """Return (end-state error, max error over the checkpoints), rad."""
    difference = np.abs(np.asarray(theta) - reference)
    return float(difference[..., -1].max()), float(difference.max())


def _mujoco_run(config, tensions, theta0, omega0, timestep, integrator, **equality):
    """
    Roll the sample out in MuJoCo; return checkpoints, (wall, CPU) s, equality violation.

    The violation is None if MuJoCo found the simulation unstable (it then
    resets the state and goes on, so that the end state may look fine).

    Only the rollout calls are timed; the CPU time is this process's, all
    threads. The rollout records every step's state, so it is called in
    chunks of at most :data:`CHUNK_STEPS` steps, each starting from the
    last state of the one before.
    """
    model = mujoco_rig.rig_model(config.geometry, config.dynamics, timestep, integrator,
                                 **equality)
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS.value
    state = np.zeros((len(theta0), mujoco.mj_stateSize(model, spec)))
    # Full-physics state: time, qpos (phi, theta), qvel (phi', theta').
    state[:, 1:3] = mujoco_rig.joint_positions(theta0)
    state[:, 3:5] = mujoco_rig.joint_velocities(omega0)
    datas = [mujoco.MjData(model) for _ in range(THREADS)]
    buffers = {}
    checkpoints, violation, seconds, cpu, done, unstable = [], 0.0, 0.0, 0.0, 0, False
    with rollout.Rollout(nthread=THREADS) as pool:
        for t in CHECKPOINTS:
            target = round(t / timestep)
            if not math.isclose(target * timestep, t, rel_tol=1e-9):
                raise ValueError(f'time step {timestep:g} s does not divide {t:g} s')
            while done < target:
                steps = min(CHUNK_STEPS, target - done)
                if steps not in buffers:
                    buffers[steps] = (
                        np.tile(mujoco_rig.controls(tensions), (len(theta0), steps, 1)),
                        np.empty((len(theta0), steps, state.shape[1])))
                control, out = buffers[steps]
                start, start_cpu = time.perf_counter(), time.process_time()
                pool.rollout(model, datas, state, control, state=out)
                seconds += time.perf_counter() - start
                cpu += time.process_time() - start_cpu
                violation = max(violation, float(np.abs(out[:, :, 1] - out[:, :, 2] / 2).max()))
                # MuJoCo warns and resets a simulation that blows up (its
                # warning counters do not survive the rollout): the reset
                # shows as a clock that went back to zero.
                unstable = unstable or not np.allclose(out[:, -1, 0], (done + steps) * timestep,
                                                       rtol=1e-9, atol=0.5 * timestep)
                state = out[:, -1].copy()
                done += steps
            checkpoints.append(state[:, 2].copy())
    return np.array(checkpoints).T, (seconds, cpu), None if unstable else violation


def _mujoco_rows(config, tensions, theta0, omega0, reference, grid_size):
    """Search each integrator's largest step of each criterion; time and scale it."""
    rows = {}
    for integrator in INTEGRATORS:
        tried = []
        for timestep in STEPS:
            theta, (seconds, cpu), violation = _mujoco_run(config, tensions, theta0, omega0,
                                                           timestep, integrator)
            end, along = _errors(theta, reference)
            if violation is None:  # blew up and was reset: no accuracy to speak of
                end = along = math.inf
            tried.append({'step_s': timestep, 'unstable': violation is None,
                          'end_error_rad': end,
                          'checkpoint_error_rad': along,
                          'equality_violation_rad': violation,
                          'sample_seconds': seconds,
                          'grid_seconds_scaled': seconds * grid_size / len(theta0),
                          'grid_cpu_seconds_scaled': cpu * grid_size / len(theta0)})
            held = 'unstable' if violation is None else f'<= {violation:.1e} rad'
            print(f'MuJoCo {integrator} step {timestep:g} s: end error {end:.1e} rad, '
                  f'checkpoints {along:.1e} rad, |phi - theta/2| {held}, '
                  f'{seconds:.2f} s ({cpu:.2f} CPU s) for {len(theta0)}', flush=True)
            if along <= ACCURACY:
                break
        end_ok = [row for row in tried if row['end_error_rad'] <= ACCURACY]
        along_ok = [row for row in tried if row['checkpoint_error_rad'] <= ACCURACY]
        rows[integrator] = {'tried': tried,
                            'end_state': end_ok[0] if end_ok else None,
                            'checkpoints': along_ok[0] if along_ok else None}
    return rows


def _batch_rows(config, tensions, theta, omega, sample, reference):
    """integrate_many's loosest rtol of each criterion on the sample, timed on the grid."""
    found = {}
    for rtol in (1e-3, 1e-4) + BATCH_RTOLS + (1e-10,):
        ends = np.array([integrate_many(config.geometry, config.dynamics, tensions,
                                        theta[sample], omega[sample], t, rtol=rtol,
                                        atol=rtol * 1e-2).theta for t in CHECKPOINTS]).T
        end, along = _errors(ends, reference)
        if 'end_state' not in found and end <= ACCURACY:
            found['end_state'] = {'rtol': rtol, 'end_error_rad': end,
                                  'checkpoint_error_rad': along}
        if along <= ACCURACY:
            found['checkpoints'] = {'rtol': rtol, 'end_error_rad': end,
                                    'checkpoint_error_rad': along}
            break
    # The grid is large enough for the compiled engine, whose first call in a
    # process compiles it (bench_batch times that call apart): not part of a run.
    integrate_many(config.geometry, config.dynamics, tensions, theta, omega, 1e-3)
    timed = {}
    for row in found.values():
        rtol = row['rtol']
        if rtol not in timed:
            start, start_cpu = time.perf_counter(), time.process_time()
            result = integrate_many(config.geometry, config.dynamics, tensions, theta, omega,
                                    T_END, rtol=rtol, atol=rtol * 1e-2)
            timed[rtol] = (time.perf_counter() - start, time.process_time() - start_cpu,
                           float(np.median(result.evaluations)))
            print(f'integrate_many at rtol {rtol:g}: {theta.size} trajectories in '
                  f'{timed[rtol][0]:.1f} s ({timed[rtol][1]:.1f} CPU s)', flush=True)
        row['grid_seconds'], row['grid_cpu_seconds'], row['evaluations_median'] = timed[rtol]
    return found


def _one_trajectory(config, tensions):
    """Time PenalisedRig and integrate_many (N = 1) against LSODA and Radau, equally accurate."""
    theta0, omega0 = config.theta0, config.omega0
    reference = _reference(config, tensions, [theta0], [omega0])[0]
    geometry, dynamics = config.geometry, config.dynamics

    def penalised(rtol):
        rig = PenalisedRig(geometry, dynamics, theta0, omega0, rtol=rtol, atol=rtol * 1e-2)
        rig.set_tensions(tensions)
        return [rig.advance(t)[0] for t in CHECKPOINTS]

    def batch_of_one(rtol):
        return [integrate_many(geometry, dynamics, tensions, [theta0], [omega0], t, rtol=rtol,
                               atol=rtol * 1e-2).theta[0] for t in CHECKPOINTS]

    def batch_timed(rtol):  # one run to the end: what the timing measures
        integrate_many(geometry, dynamics, tensions, [theta0], [omega0], T_END, rtol=rtol,
                       atol=rtol * 1e-2)

    def scipy_method(method):
        def rhs(_t, y):
            return (y[1], float(acceleration(geometry, dynamics, tensions, y[0], y[1])))

        def run(rtol):
            return solve_ivp(rhs, (0.0, T_END), (theta0, omega0), method=method, rtol=rtol,
                             atol=rtol * 1e-2, t_eval=CHECKPOINTS).y[0]
        return run

    methods = {'PenalisedRig (DOP853, restarts at the limits)': (penalised, penalised),
               'integrate_many, N = 1': (batch_of_one, batch_timed),
               'scipy solve_ivp LSODA': (scipy_method('LSODA'),) * 2,
               'scipy solve_ivp Radau': (scipy_method('Radau'),) * 2}
    rows = {}
    for name, (checked, timed) in methods.items():
        for rtol in SCIPY_RTOLS:
            end, along = _errors(checked(rtol), reference)
            if along <= ACCURACY:
                timings = []
                for _ in range(REPEATS):
                    start = time.perf_counter()
                    timed(rtol)
                    timings.append(time.perf_counter() - start)
                rows[name] = {'rtol': rtol, 'end_error_rad': end, 'checkpoint_error_rad': along,
                              'seconds': min(timings)}
                print(f'one trajectory, {name} at rtol {rtol:g}: {min(timings) * 1e3:.1f} ms '
                      f'(checkpoint error {along:.1e} rad)', flush=True)
                break
    return rows


def main(argv=None):
    """Run the benchmark, print its figures and write them; return the exit status."""
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--sample', type=int, default=4,
                        help='random trajectories of the grid run in MuJoCo and checked, '
                             'besides its four corners')
    parser.add_argument('--results', default=DEFAULT_PATH,
                        help='results file to update (default bench/results.json)')
    args = parser.parse_args(argv)
    check_source_tree(args.results)
    config, analysis = _case()
    tensions = np.array(analysis.tensions)
    dynamics = config.dynamics
    theta, omega = np.meshgrid(np.linspace(dynamics.theta_min, dynamics.theta_max, GRID),
                               np.linspace(-OMEGA_MAX, OMEGA_MAX, GRID))
    theta, omega = theta.ravel(), omega.ravel()
    date, load, wall_cpu = utc_now(), load_average(), process_cpu_seconds()
    wall = time.monotonic()
    # The four corners of the grid (the fastest starts at the joint limits: the
    # deepest into the stiff penalty) and a random draw of the rest.
    corners = np.array([0, GRID - 1, GRID * (GRID - 1), GRID * GRID - 1])
    others = np.setdiff1d(np.arange(theta.size), corners)
    sample = np.concatenate([corners, np.random.default_rng(SAMPLE_SEED).choice(
        others, args.sample, replace=False)])
    reference = _reference(config, tensions, theta[sample], omega[sample])
    mujoco_rows = _mujoco_rows(config, tensions, theta[sample], omega[sample], reference,
                               theta.size)
    # The soft equality at MuJoCo's default settings, at RK4's step of the checkpoints.
    chosen = mujoco_rows['RK4']['checkpoints'] or mujoco_rows['RK4']['tried'][-1]
    default_theta, _, default_violation = _mujoco_run(
        config, tensions, theta[sample], omega[sample], chosen['step_s'], 'RK4',
        **DEFAULT_EQUALITY)
    default_end, default_along = _errors(default_theta, reference)
    print(f'MuJoCo RK4, default equality settings, step {chosen["step_s"]:g} s: end error '
          f'{default_end:.1e} rad, checkpoints {default_along:.1e} rad, |phi - theta/2| <= '
          f'{default_violation if default_violation is not None else math.inf:.1e} rad',
          flush=True)
    batch_rows = _batch_rows(config, tensions, theta, omega, sample, reference)
    ratios, cpu_ratios = {}, {}
    for criterion in ('end_state', 'checkpoints'):
        candidates = [rows[criterion] for rows in mujoco_rows.values() if rows[criterion]]
        if candidates and criterion in batch_rows:
            best = min(candidates, key=lambda row: row['grid_seconds_scaled'])
            ratios[criterion] = best['grid_seconds_scaled'] / batch_rows[criterion]['grid_seconds']
            cpu_ratios[criterion] = (best['grid_cpu_seconds_scaled']
                                     / batch_rows[criterion]['grid_cpu_seconds'])
            print(f'{criterion}: integrate_many {ratios[criterion]:.1f}x faster than the best '
                  f'MuJoCo integrator ({cpu_ratios[criterion]:.1f}x in CPU time)', flush=True)
    single = _one_trajectory(config, tensions)
    section = {
        'machine': machine_info(), 'date': date, 'load_average_at_start': load,
        'settings': {'grid': GRID, 'trajectories': int(theta.size), 't_end_s': T_END,
                     'omega_max_rad_s': OMEGA_MAX, 'sample': int(sample.size),
                     'sample_random': args.sample, 'sample_corners': int(corners.size),
                     'case': 'config/paper_sim_stable.yaml', 'accuracy_rad': ACCURACY,
                     'checkpoints_s': CHECKPOINTS, 'steps_s': STEPS, 'threads': THREADS,
                     'mujoco': mujoco.__version__,
                     'reference': 'PenalisedRig, DOP853 rtol 1e-12, restarted at the limits'},
        'mujoco': mujoco_rows,
        'default_equality': {'step_s': chosen['step_s'], 'end_error_rad': default_end,
                             'checkpoint_error_rad': default_along,
                             'equality_violation_rad': default_violation},
        'integrate_many': batch_rows,
        'speedup_against_best_mujoco': ratios,
        'speedup_against_best_mujoco_cpu_time': cpu_ratios,
        'one_trajectory': single,
        'wall_seconds': time.monotonic() - wall,
    }
    # CPU time of the other processes meanwhile: was the machine quiet?
    others = other_cpu_seconds(wall_cpu, process_cpu_seconds(), {os.getpid()})
    section['cpu_others_percent_of_core'] = 100 * others / section['wall_seconds']
    write_section('mujoco', section, args.results)
    print(f'figures written to {args.results} (mujoco), load average at start {load}, '
          f'{section["wall_seconds"]:.0f} s')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
