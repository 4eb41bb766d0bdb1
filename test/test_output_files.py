"""The tools' output files: checked before the work, written whole or not at all, strict JSON."""

import json
import os

from musculo_ros.core.errors import InvalidParameter
from musculo_ros.tools.output_files import (check_output_directory, check_output_file,
                                            json_text, NotJsonNumber, write_atomically)
import pytest


def test_a_file_is_written_whole_and_takes_the_mode_open_would_give(tmp_path):
    path = tmp_path / 'out.json'
    assert write_atomically(path, lambda stream: stream.write('{"a": 1}\n')) == str(path)
    assert json.loads(path.read_text()) == {'a': 1}
    mask = os.umask(0o022)
    os.umask(mask)
    assert path.stat().st_mode & 0o777 == 0o666 & ~mask
    assert [p.name for p in tmp_path.iterdir()] == ['out.json']


def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path):
    path = tmp_path / 'analysis.json'
    path.write_text('old\n')

    def half_then_fail(stream):
        stream.write('{"half": ')
        raise ValueError('Out of range float values are not JSON compliant')
    with pytest.raises(ValueError):
        write_atomically(path, half_then_fail)
    assert path.read_text() == 'old\n'
    assert [p.name for p in tmp_path.iterdir()] == ['analysis.json']


def test_without_overwrite_an_existing_file_is_kept_and_a_refused_check_writes_nothing(
        tmp_path):
    path = tmp_path / 'new.yaml'
    path.write_text('mine\n')
    with pytest.raises(FileExistsError):
        write_atomically(path, lambda stream: stream.write('theirs\n'), overwrite=False)
    assert path.read_text() == 'mine\n'
    other = tmp_path / 'other.yaml'

    def refuse(temporary):
        assert open(temporary).read() == 'bad\n'  # the check sees the written content
        raise InvalidParameter('--write-params', 'does not load')
    with pytest.raises(InvalidParameter):
        write_atomically(other, lambda stream: stream.write('bad\n'), check=refuse)
    assert sorted(p.name for p in tmp_path.iterdir()) == ['new.yaml']


def test_bytes_are_written_in_binary(tmp_path):
    path = tmp_path / 'figure.png'
    write_atomically(path, lambda stream: stream.write(b'\x89PNG\r\n\x1a\n'), binary=True)
    assert path.read_bytes() == b'\x89PNG\r\n\x1a\n'


def test_output_paths_are_checked(tmp_path):
    existing = tmp_path / 'file'
    existing.write_text('')
    check_output_file('--out', tmp_path / 'new.png')
    check_output_file('--out', existing)
    for path, overwrite, reason in (
            (tmp_path, True, f'{tmp_path} is a directory'),
            (existing, False, f'{existing} exists: not overwritten'),
            (tmp_path / 'none' / 'x.png', True,
             f'cannot write {tmp_path / "none" / "x.png"}: no directory {tmp_path / "none"}')):
        with pytest.raises(InvalidParameter) as raised:
            check_output_file('--out', path, overwrite=overwrite)
        assert str(raised.value) == f'--out: {reason}'
    check_output_directory('--out', tmp_path)
    check_output_directory('--out', tmp_path / 'new' / 'deeper')
    for path, reason in ((existing, f'{existing} exists and is not a directory'),
                         (existing / 'sub', f'cannot create {existing / "sub"}: {existing} is '
                                            'not a directory')):
        with pytest.raises(InvalidParameter) as raised:
            check_output_directory('--out', path)
        assert str(raised.value) == f'--out: {reason}'


def test_json_is_strict_and_names_a_non_finite_field():
    assert json_text({'a': [1.0, None]}) == '{"a": [1.0, null]}'
    with pytest.raises(NotJsonNumber, match=r'^model\.rms_deviation_rad is not a finite number'):
        json_text({'samples': 3, 'model': {'rms_deviation_rad': float('inf')}})
    with pytest.raises(NotJsonNumber, match=r'^equilibria\[1\] is not a finite number'):
        json_text({'equilibria': [0.1, float('nan')]})
