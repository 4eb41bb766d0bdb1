"""What analyze_bag finds in one run, as JSON: strict, SI keys, the release's start."""

import json
import math

from musculo_ros.core.observation import MonitorSettings
from musculo_ros.core.run_analysis import analyse_recording
import numpy as np
from test_run_analysis import command, simulated


def test_a_release_read_in_counts_puts_its_start_in_the_json(paper_config):
    config = paper_config('paper_rig_stable')
    times = np.arange(0.0, 2.0, 0.005)
    recording = simulated(config, times, command(config), release_at=0.3, effort=False)
    settings = MonitorSettings.from_parameters()
    recording.theta = settings.resolution * np.floor(recording.theta / settings.resolution)
    analysis = analyse_recording(recording, config, settings)
    document = json.loads(json.dumps(analysis.as_dict(), allow_nan=False))
    start = document['model']['start']
    assert start == {'release_instant_s': analysis.release.instant,
                     'held_angle_rad': analysis.release.angle,
                     'crossing_delay_s': analysis.release.crossing_delay,
                     'resolution_rad': settings.resolution}
    assert document['timed_from'] == 'release'
    assert document['run_start_stamp_s'] == analysis.t_start


def test_a_commanded_run_has_no_release_and_a_missing_measure_is_null(paper_config):
    config = paper_config('paper_sim_unstable')
    times = np.arange(0.0, 1.0, 0.01)
    analysis = analyse_recording(simulated(config, times, command(config)), config)
    assert analysis.release is None
    assert math.isnan(analysis.settling_time)  # diverging: it never settles
    document = json.loads(json.dumps(analysis.as_dict(), allow_nan=False))
    assert document['model']['start'] is None
    assert document['settling_time_s'] is None
    assert document['verdict'] == analysis.verdict.value
