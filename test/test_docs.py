"""The generated pages of docs/: up to date with their sources, and made from them."""

import copy
import importlib.util
import json
import re
import subprocess

from conftest import REPO
import numpy as np
import pytest

_SPEC = importlib.util.spec_from_file_location('gen_docs', REPO / 'scripts' / 'gen_docs.py')
gen_docs = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(gen_docs)  # also puts bench/ on sys.path
import machine  # noqa: E402, I100 - bench/machine.py, on the path gen_docs set
import readme_tables  # noqa: E402
import results  # noqa: E402


@pytest.mark.parametrize('path', sorted(gen_docs.PAGES))
def test_the_committed_page_is_what_the_generator_writes(path):
    committed = (REPO / path).read_text()
    assert committed == gen_docs.PAGES[path](), (
        f'{path} is out of date: run `python scripts/gen_docs.py` and commit it')


def test_the_parameters_page_lists_every_parameter_with_its_default_and_unit():
    page = gen_docs.parameters_page()
    rows = {}  # a name may be in several nodes' tables (joint_name, diagnostic_rate)
    for line in page.splitlines():
        if line.startswith('| `'):
            rows.setdefault(line.split('|')[1].strip(' `'), []).append(line)
    for spec in gen_docs.node_parameters.ALL_PARAMETERS:
        unit = f'| {spec.unit} |' if spec.unit != '-' else '|  |'
        default = f'| {gen_docs._value(spec.default)} |'
        assert any(unit in row and default in row for row in rows.get(spec.name, ())), spec.name


def test_the_parameters_page_marks_the_commanders_run_time_parameters():
    page = gen_docs.parameters_page()
    commander = page.split('## `commander`')[1].split('## ')[0]
    live = {line.split('|')[1].strip(' `') for line in commander.splitlines()
            if line.startswith('| `') and line.split('|')[6].strip() == 'yes'}
    assert live == {'publish_rate', 'ramp_time'}  # of its own; theta_d etc. are the rig's
    rig = page.split('## The rig')[1].split('## ')[0]
    assert '| `theta_d` |' in rig and '| yes |' in rig.split('| `theta_d` |')[1].splitlines()[0]


def test_the_latency_prose_gives_the_figures_of_the_results_file():
    figures = json.loads(gen_docs.RESULTS.read_text())
    page = gen_docs.performance_page()
    run = figures['sim_rig']['runs']['100']['latency']['publish_to_callback']
    expected = (f'after {readme_tables.number(run["p50_ms"])} ms (p50; p99 '
                f'{readme_tables.number(run["p99_ms"])} ms')
    assert expected in page


def test_a_changed_result_changes_the_performance_page(tmp_path):
    figures = json.loads(gen_docs.RESULTS.read_text())
    changed = copy.deepcopy(figures)
    changed['sim_rig']['runs']['100']['latency']['publish_to_callback']['p50_ms'] = 123.4
    path = tmp_path / 'results.json'
    path.write_text(json.dumps(changed))
    page = gen_docs.performance_page(path)
    assert page != (REPO / 'docs' / 'performance.md').read_text()
    assert 'after 123 ms (p50;' in page


def _sim_rig_section(path, p99_ms, rest, moving, floor_p99_ms=None, on_grid_p99_ms=None):
    """Return the sim_rig section of the page made from the file with these figures."""
    figures = json.loads(gen_docs.RESULTS.read_text())
    section = figures['sim_rig']
    default = section['runs']['100']
    default['latency']['publish_to_callback']['p99_ms'] = p99_ms
    default['steady']['cpu_sim_rig_percent_of_core'] = rest
    default['moving']['cpu_sim_rig_percent_of_core'] = moving
    section.pop('floor', None)
    if floor_p99_ms is not None:
        spread = {'p50_ms': 1.25, 'p99_ms': floor_p99_ms, 'max_ms': 4.0}
        section['floor'] = {'publish_to_callback': spread,
                            'publish_to_dds_write': dict(spread, p50_ms=0.75)}
        if on_grid_p99_ms is not None:
            section['floor']['publish_to_callback_with_grid_wait_p99_ms'] = on_grid_p99_ms
    path.write_text(json.dumps(figures))
    page = gen_docs.performance_page(path)
    return page.split(f"## {gen_docs.PERFORMANCE_TITLES['sim_rig']}\n")[1].split('\n## ')[0]


def test_the_sim_rig_goals_met_are_said_with_the_figures(tmp_path):
    text = _sim_rig_section(tmp_path / 'results.json', 1.875, 14.25, 14.75, floor_p99_ms=0.625)
    assert 'a p99 of at most 2 ms: 1.88 ms (goal met)' in text
    assert 'at rest and while moving: 14.2 % and 14.8 % (goal met)' in text
    assert 'p50 1.25 ms, p99 0.625 ms (its write p50 0.750 ms after the publish)' in text
    assert 'That leaves 1.38 ms at p99 for the wait for the grid, which is up to 1 ms.' in text


def test_the_sim_rig_goals_missed_say_so_and_a_floor_above_the_goal_says_it_is_out_of_reach(
        tmp_path):
    text = _sim_rig_section(tmp_path / 'results.json', 9.5, 14.0, 17.0, floor_p99_ms=2.5)
    assert 'a p99 of at most 2 ms: 9.50 ms (goal missed)' in text
    assert 'at rest and while moving: 14.0 % and 17.0 % (goal missed)' in text
    assert 'a p99 of 2 ms is out of reach of rclpy on this machine' in text


def test_the_sim_rig_floor_waiting_for_the_grid_above_the_goal_says_it_is_out_of_reach(
        tmp_path):
    text = _sim_rig_section(tmp_path / 'results.json', 4.25, 8.0, 7.0, floor_p99_ms=1.5,
                            on_grid_p99_ms=2.375)
    assert 'its p99 would be 2.38 ms: a p99 of 2 ms is out of reach of an answer on the grid' \
        in text
    assert "sim_rig's p99 is 1.88 ms above that" in text


def test_the_floors_p99_with_the_grid_wait_is_the_quantile_of_latency_plus_a_uniform_wait():
    import bench_sim_rig  # noqa: I100 - bench/, on the path gen_docs set
    # No latency: the wait alone, uniform on [0, 1], has its p99 at 0.99.
    assert abs(bench_sim_rig.percentile_with_grid_wait([0.0] * 10, 1.0) - 0.99) < 1e-9
    # Against the sum drawn at random: latencies on [1, 1.5], waits on [0, 1].
    rng = np.random.default_rng(19)
    latencies = rng.uniform(1.0, 1.5, 500)
    drawn = latencies + rng.uniform(0.0, 1.0, (400, 500))
    assert abs(bench_sim_rig.percentile_with_grid_wait(latencies, 1.0)
               - np.quantile(drawn, 0.99)) < 0.01


def test_the_sim_rig_section_without_a_floor_still_gives_the_goal(tmp_path):
    text = _sim_rig_section(tmp_path / 'results.json', 9.5, 14.0, 14.0)
    assert '(goal missed); sim_rig on at most 15 %' in text
    assert 'bare echo' not in text


def test_the_live_views_floor_is_on_the_performance_page(tmp_path):
    figures = json.loads(gen_docs.RESULTS.read_text())
    view = figures['rig_view']
    view['rclpy_floor'] = {'message': {'cpu_percent_of_core': 8.25,
                                       'joint_states_taken_in_all': 30010},
                           'serialized': {'cpu_percent_of_core': 4.75,
                                          'joint_states_taken_in_all': 30011}}
    view['joint_states_sent_in_all'] = 30012
    view['cpu_percent_of_core'] = 6.5
    view['cpu_over_serialized_floor_percent_of_core'] = 6.5 - 4.75
    path = tmp_path / 'results.json'
    path.write_text(json.dumps(figures))
    section = gen_docs.performance_page(path).split('## The live view: rig_view')[1]
    section = section.split('\n## ')[0]
    assert '| 6.5 % of one core | 8.2 % / 4.8 % | +1.8 % |' in section
    assert 'took 30010 (messages) and 30011 (serialized)' in section
    assert '6.5 % is within it' in section


def _encoder_sections(path, others=0.5, **changes):
    """Return the two encoder_driver sections of the page made from ``changes`` to the file."""
    figures = json.loads(gen_docs.RESULTS.read_text())
    for name, (rate, p99_ms, cpu_percent, lost) in changes.items():
        section = copy.deepcopy(figures['encoder_driver'])
        section['settings'].update(rate_hz=rate, duration_s=30.0)
        section['latency_send_to_joint_state_ms'] = {'p50': 0.41, 'p99': p99_ms, 'max': 2.5}
        section['cpu_driver_percent_of_core'] = cpu_percent
        section['frames_lost_by_driver'] = lost
        section['cpu_others_percent_of_core'] = others
        figures[name] = section
    path.write_text(json.dumps(figures))
    page = gen_docs.performance_page(path)
    return [page.split(title)[1].split('\n## ')[0] if title in page else None
            for title in (gen_docs.PERFORMANCE_TITLES['encoder_driver'],
                          gen_docs.PERFORMANCE_TITLES['encoder_driver_1000'])]


def test_the_encoder_driver_at_1000_frames_per_s_is_beside_the_9000_with_its_goals(tmp_path):
    at_9000, at_1000 = _encoder_sections(tmp_path / 'results.json',
                                         encoder_driver=(9000.0, 3.5, 58.0, 0),
                                         encoder_driver_1000=(1000.0, 0.87, 11.4, 0))
    assert 'offered 1000 CiA 406 TPDO1 frames/s for 30 s' in at_1000
    assert '| p50 0.41 ms, p99 0.87 ms, max 2.5 ms | 11 % of one core,' in at_1000
    assert 'at most 1 ms: 0.87 ms (goal met)' in at_1000
    assert 'on at most 15 % of one core: 11.4 % (goal met)' in at_1000
    assert 'no frame lost by the driver: every frame delivered was decoded (goal met)' in at_9000
    assert at_9000.count('(goal') == 1  # no latency or CPU goal at 9000 frames/s
    assert 'indicative' not in at_1000


def test_the_encoder_driver_goals_missed_and_a_busy_machine_are_said_so(tmp_path):
    at_9000, at_1000 = _encoder_sections(tmp_path / 'results.json', others=150.0,
                                         encoder_driver=(9000.0, 3.5, 58.0, 3),
                                         encoder_driver_1000=(1000.0, 1.5, 20.0, 0))
    assert 'no frame lost by the driver: 3 lost (goal missed)' in at_9000
    assert 'at most 1 ms: 1.5 ms (goal missed)' in at_1000
    assert 'on at most 15 % of one core: 20.0 % (goal missed)' in at_1000
    assert 'Other processes took 150 % of one core meanwhile' in at_1000


def test_make_benchs_two_encoder_driver_runs_write_the_two_sections_the_page_shows():
    import bench_encoder_driver  # noqa: I100 - bench/, on the path gen_docs set
    makefile = (REPO / 'Makefile').read_text()
    runs = re.findall(r'python bench/bench_encoder_driver.py(.*)', makefile)
    rates = [float(re.search(r'--rate (\S+)', run).group(1)) if '--rate' in run
             else bench_encoder_driver.DEFAULT_RATE for run in runs]
    names = [bench_encoder_driver.section_name(rate) for rate in rates]
    assert names == ['encoder_driver', 'encoder_driver_1000']
    shown = [name for name, _ in readme_tables.TABLES]
    assert set(names) <= set(shown) and set(names) <= set(gen_docs.PERFORMANCE_PROSE)


def test_a_results_file_without_the_1000_frames_per_s_run_still_makes_the_page(tmp_path):
    figures = json.loads(gen_docs.RESULTS.read_text())
    figures.pop('encoder_driver_1000', None)
    path = tmp_path / 'results.json'
    path.write_text(json.dumps(figures))
    page = gen_docs.performance_page(path)
    assert gen_docs.PERFORMANCE_TITLES['encoder_driver_1000'] not in page
    assert "the goal of a p99 of at most 1 ms is set at a real encoder's 1,000 frames/s" in page


def test_every_table_names_the_cpu_the_cores_the_date_and_the_commit():
    figures = json.loads(gen_docs.RESULTS.read_text())
    for name, section in figures.items():
        line = readme_tables.machine_line(section)
        info = section['machine']
        assert info['cpu_model'] in line and f'{info["nproc"]} cores' in line, name
        assert section['date'][:10] in line and info['commit'][:7] in line, name


def test_the_tables_name_the_pinned_wheel_and_say_when_the_tree_had_changes():
    section = {'date': '2026-01-01T00:00:00+00:00', 'machine': {
        'nproc': 2, 'cpu_model': 'Some CPU', 'python': '3.11.7', 'rclpy': '7.1.5',
        'rclpy_wheel': '7.1.6', 'rmw': 'rmw_fastrtps_cpp', 'commit': 'a' * 40,
        'uncommitted_changes': ['bench/machine.py'], 'uncommitted_changes_allowed': True}}
    line = readme_tables.machine_line(section)
    assert 'pinned wheel ros-jazzy-rclpy 7.1.6' in line
    assert '**with uncommitted changes**' in line and 'bench/machine.py' in line
    assert machine.ALLOW_UNCOMMITTED in line
    section['machine']['uncommitted_changes'] = []
    assert 'uncommitted' not in readme_tables.machine_line(section)


def test_the_benchmarks_refuse_to_write_the_results_file_from_a_changed_tree(
        monkeypatch, tmp_path):
    monkeypatch.delenv(machine.ALLOW_UNCOMMITTED, raising=False)
    monkeypatch.setattr(machine, 'uncommitted_changes', lambda: ['musculo_ros/core/model.py'])
    with pytest.raises(SystemExit) as refused:
        results.check_source_tree(results.DEFAULT_PATH)
    assert 'uncommitted changes (musculo_ros/core/model.py)' in str(refused.value)
    assert machine.ALLOW_UNCOMMITTED in str(refused.value)
    # The committed file stands in for bench/results.json: nothing is written to it.
    committed = tmp_path / 'results.json'
    monkeypatch.setattr(results, 'DEFAULT_PATH', str(committed))
    with pytest.raises(SystemExit):
        results.write_section('model', {'figure_ms': 1.0}, str(committed))
    assert not committed.exists()


def test_the_override_lets_a_changed_tree_write_and_a_scratch_file_is_never_refused(
        monkeypatch, tmp_path):
    monkeypatch.setattr(machine, 'uncommitted_changes', lambda: ['musculo_ros/core/model.py'])
    monkeypatch.delenv(machine.ALLOW_UNCOMMITTED, raising=False)
    scratch = tmp_path / 'results.json'
    results.write_section('model', {'figure_ms': 1.0}, str(scratch))
    assert json.loads(scratch.read_text()) == {'model': {'figure_ms': 1.0}}
    monkeypatch.setenv(machine.ALLOW_UNCOMMITTED, '1')
    results.check_source_tree(results.DEFAULT_PATH)  # no SystemExit


def test_a_changed_source_file_counts_and_the_results_file_and_its_page_do_not(
        monkeypatch, tmp_path):
    files = ('bench/results.json', 'docs/performance.md', 'musculo_ros/core/model.py')
    for name in files:
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text('committed\n')
    git = ['git', '-C', str(tmp_path), '-c', 'user.name=test', '-c', 'user.email=test@test']
    for command in (['init', '-q'], ['add', '.'], ['commit', '-q', '-m', 'the source']):
        subprocess.run(git + command, check=True, capture_output=True)
    monkeypatch.setattr(machine, '_REPOSITORY', str(tmp_path))
    assert machine.uncommitted_changes() == []
    for name in files[:2]:
        (tmp_path / name).write_text('written by make bench\n')
    assert machine.uncommitted_changes() == []
    (tmp_path / files[2]).write_text('changed\n')
    assert machine.uncommitted_changes() == ['musculo_ros/core/model.py']


def test_the_dependability_page_renders_the_soak_it_is_given(tmp_path):
    summary = json.loads(gen_docs.SOAK_SUMMARY.read_text())
    summary.pop('note', None)
    summary['demo'] = {'passed': 17, 'total': 20, 'wall_min': 40.0, 'wall_median': 45.5,
                       'wall_max': 61.25, 'left_processes': 1}
    summary['machine'].update(cpu_model='Intel Xeon', commit='b' * 40, uncommitted_changes=True)
    path = tmp_path / 'summary.json'
    path.write_text(json.dumps(summary))
    page = gen_docs.dependability_page(path)
    assert '| `make demo` | 17 of 20 | 40.0 / 45.5 / 61.2 s | 1 |' in page
    assert 'Intel Xeon' in page and 'commit bbbbbbb **with uncommitted changes**' in page
    assert page != (REPO / 'docs' / 'dependability.md').read_text()


def test_the_soak_option_refuses_a_file_that_is_no_summary(tmp_path, capsys):
    path = tmp_path / 'summary.json'
    path.write_text('{"demo": {}}')
    assert gen_docs.main(['--soak', str(path)]) == 2
    assert '--soak' in capsys.readouterr().err
    assert gen_docs.SOAK_SUMMARY.read_text() != path.read_text()


def test_the_readme_stays_a_short_guide_and_its_links_into_docs_exist():
    readme = (REPO / 'README.md').read_text()
    assert len(readme.splitlines()) <= 450
    for page in ('docs/parameters.md', 'docs/performance.md', 'docs/dependability.md',
                 'docs/theory.md', 'docs/hardware.md', 'CHANGELOG.md'):
        assert f']({page})' in readme, page
        assert (REPO / page).is_file(), page


def test_every_image_the_docs_show_exists():
    for page in [REPO / 'README.md', REPO / 'CHANGELOG.md', *sorted((REPO / 'docs').glob('*.md'))]:
        text = page.read_text()
        for part in text.split('](')[1:]:
            target = part.split(')')[0]
            if target.endswith('.png'):
                assert (page.parent / target).is_file(), f'{page.name}: {target}'


def _anchor(heading):
    """Return the anchor GitHub gives a Markdown heading."""
    return re.sub(r'[^\w\- ]', '', heading.strip().lower()).replace(' ', '-')


def test_every_link_between_the_pages_finds_its_page_and_heading():
    pages = [REPO / 'README.md', REPO / 'CHANGELOG.md', *sorted((REPO / 'docs').glob('*.md'))]
    anchors = {page.resolve(): {_anchor(line.lstrip('#')) for line in page.read_text().splitlines()
                                if line.startswith('#')} for page in pages}
    for page in pages:
        for target in re.findall(r'\]\(([^)\s]+)\)', page.read_text()):
            if target.startswith('http') or target.endswith('.png'):
                continue
            path, _, anchor = target.partition('#')
            resolved = (page.parent / path).resolve() if path else page.resolve()
            assert resolved.exists(), f'{page.name}: {target}'
            if anchor:
                assert anchor in anchors.get(resolved, ()), f'{page.name}: {target}'
