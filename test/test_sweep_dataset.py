"""sweep_dataset: the parts hold every design once; what a new sweep or a resume may go on with."""

import json

from musculo_ros.core.errors import InvalidParameter
from musculo_ros.tools import design_sweep, sweep_dataset
import numpy as np
import pytest
from test_design_sweep import serial, SWEEP  # noqa: F401 (a fixture)


def _arguments(out, *extra):
    """Return (args, spec, inputs) of SWEEP into ``out``."""
    args = design_sweep.build_parser().parse_args([*SWEEP, '--out', str(out), *extra])
    spec, _, inputs = design_sweep.prepare(args)
    return args, spec, inputs


def test_the_parts_of_a_dataset_hold_every_design_once(serial):  # noqa: F811 (the fixture)
    table = sweep_dataset.read_dataset(str(serial))
    assert table.column('design').to_pylist() == list(range(12))
    probability = np.array(table.column('p_converge').to_pylist(), dtype=float)
    assert np.all((probability[np.isfinite(probability)] >= 0)
                  & (probability[np.isfinite(probability)] <= 1))


def test_a_resume_keeps_the_manifests_chunk_size_and_runs_only_the_missing_parts(
        serial, tmp_path):  # noqa: F811 (the fixture imported)
    out = tmp_path / 'sweep'
    args, spec, inputs = _arguments(out)
    assert sweep_dataset.open_dataset(args, inputs, 12, 5) == (5, [0, 1, 2])
    # Chunk 1 (designs 5 to 9) finished: its part, from the reference run.
    columns = sweep_dataset.read_dataset(str(serial)).slice(5, 5).to_pydict()
    sweep_dataset.write_part(str(out), spec.space, 1, columns)
    resumed, _, inputs = _arguments(out, '--resume')
    # Another chunk size asked (a default sized for other workers): the manifest's holds.
    assert sweep_dataset.open_dataset(resumed, inputs, 12, 2) == (5, [0, 2])
    assert json.loads((out / sweep_dataset.MANIFEST).read_text())['chunk'] == 5
    assert sweep_dataset.read_dataset(str(out)).column('design').to_pylist() == [5, 6, 7, 8, 9]


def test_a_directory_of_parts_without_a_manifest_is_refused_naming_out(tmp_path):
    (tmp_path / 'part-00000.parquet').write_bytes(b'')
    args, _, inputs = _arguments(tmp_path)
    with pytest.raises(InvalidParameter) as raised:
        sweep_dataset.check_dataset(args, inputs)
    assert raised.value.parameter == '--out' and sweep_dataset.MANIFEST in str(raised.value)


def test_an_unreadable_manifest_is_refused_naming_resume(tmp_path):
    (tmp_path / sweep_dataset.MANIFEST).write_text('{"inputs": {}}')
    args, _, inputs = _arguments(tmp_path, '--resume')
    with pytest.raises(InvalidParameter) as raised:
        sweep_dataset.check_dataset(args, inputs)
    assert raised.value.parameter == '--resume' and 'cannot read' in str(raised.value)
