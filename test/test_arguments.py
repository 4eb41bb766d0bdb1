"""The tools' command line parser: a usage error is one line and exit status 2."""

import subprocess
import sys

from conftest import executable
from musculo_ros.tools.arguments import OneLineParser
import pytest

# Every tool with a command line, as a user starts it, and the usage error
# that `--no-such-option` alone gets: a missing required argument comes first.
TOOLS = {
    'analyze_bag': ([executable('analyze_bag')], 'the following arguments are required: BAG'),
    'basin_map': ([executable('basin_map')],
                  'the following arguments are required: --params-file'),
    'closed_loop_demo': ([executable('closed_loop_demo')],
                         'unrecognized arguments: --no-such-option'),
    'stability_map': ([executable('stability_map')],
                      'the following arguments are required: --params-file, --sweep'),
    'stability_report': ([executable('stability_report')],
                         'the following arguments are required: --params-file'),
    'figures': ([sys.executable, '-m', 'musculo_ros.tools.figures'],
                'the following arguments are required: --params-file'),
}


def _run(command, tmp_path):
    return subprocess.run(command, capture_output=True, text=True, timeout=120, cwd=tmp_path)


@pytest.mark.parametrize('tool', sorted(TOOLS))
def test_a_usage_error_is_one_line_and_exit_2(tool, tmp_path):
    command, message = TOOLS[tool]
    done = _run([*command, '--no-such-option'], tmp_path)
    assert done.returncode == 2
    assert done.stdout == ''
    assert done.stderr == f'{tool}: error: {message}\n'


@pytest.mark.parametrize('tool', sorted(TOOLS))
def test_help_still_shows_the_usage(tool, tmp_path):
    done = _run([*TOOLS[tool][0], '--help'], tmp_path)
    assert done.returncode == 0
    assert done.stdout.startswith('usage: ')


def test_a_bad_value_names_the_option_in_one_line(capsys):
    parser = OneLineParser(prog='python -m musculo_ros.tools.example')
    parser.add_argument('--rate', type=float)
    with pytest.raises(SystemExit) as ended:
        parser.parse_args(['--rate', 'fast'])
    assert ended.value.code == 2
    assert capsys.readouterr().err == ('example: error: argument --rate: invalid float value: '
                                       "'fast'\n")
