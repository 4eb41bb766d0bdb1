"""
The Parquet dataset of a design sweep: its parts, its manifest, and what a resume goes on with.

A sweep's ``--out`` is a directory: one ``part-NNNNN.parquet`` per
finished chunk of designs (chunk k holds the designs [k K, (k + 1) K) of
the sample, for the chunk size K), each written whole or not at all, and
the manifest ``_sweep.json``: the run's inputs and K. A resumed sweep
needs the same inputs and keeps the manifest's K, whatever its own
default, so that its chunks are the ones whose parts exist.
"""

import json
import os

from musculo_ros.core.design_space import ColumnKind, design_columns
from musculo_ros.core.errors import InvalidParameter
from musculo_ros.tools.output_files import write_atomically

MANIFEST = '_sweep.json'  # a leading underscore: pyarrow's dataset reader skips it


def schema(space):
    """Return the pyarrow schema of the results of ``space``."""
    import pyarrow as pa
    types = {ColumnKind.INT: pa.int64(), ColumnKind.FLOAT: pa.float64(),
             ColumnKind.BOOL: pa.bool_(), ColumnKind.TEXT: pa.string(),
             ColumnKind.INTERVALS: pa.list_(pa.list_(pa.float64()))}
    return pa.schema([pa.field(c.name, types[c.kind],
                               metadata={'unit': c.unit, 'description': c.description})
                      for c in design_columns(space)])


def part_path(out, chunk_index):
    return os.path.join(out, f'part-{chunk_index:05d}.parquet')


def write_part(out, space, chunk_index, columns):
    """Write one finished chunk's columns as one Parquet file, whole or not at all."""
    import pyarrow as pa
    import pyarrow.parquet as pq
    table = pa.table(columns, schema=schema(space))
    write_atomically(part_path(out, chunk_index),
                     lambda stream: pq.write_table(table, stream), binary=True)


def read_dataset(out):
    """Return the dataset of ``out`` as a pyarrow Table sorted by design."""
    import pyarrow.parquet as pq
    table = pq.read_table(out)
    return table.sort_by('design')


def chunk_bounds(count, size):
    return [(start, min(start + size, count)) for start in range(0, count, size)]


def pending_chunks(out, count, chunk):
    """Return the indices of the chunks of ``count`` designs, ``chunk`` a part, not yet written."""
    return [k for k in range(len(chunk_bounds(count, chunk)))
            if not os.path.exists(part_path(out, k))]


def check_dataset(args, inputs):
    """
    Refuse an ``--out`` this run may not write into; return the chunk size of its manifest.

    A new sweep needs a directory without one (None is returned);
    ``--resume`` needs the same inputs, and goes on in the manifest's chunks.
    """
    manifest_path = os.path.join(args.out, MANIFEST)
    if not os.path.exists(manifest_path):
        if os.path.isdir(args.out) and any(name.endswith('.parquet')
                                           for name in os.listdir(args.out)):
            raise InvalidParameter('--out', f'{args.out} holds Parquet files but no {MANIFEST}')
        return None
    if not args.resume:
        raise InvalidParameter('--out', f'{args.out} holds a sweep already: pass --resume '
                                        'to go on with it, or choose another directory')
    try:
        with open(manifest_path, encoding='utf-8') as stream:
            manifest = json.load(stream)
        stored, chunk = manifest['inputs'], int(manifest['chunk'])
    except (OSError, ValueError, KeyError, TypeError) as error:
        raise InvalidParameter('--resume', f'cannot read {manifest_path}: {error}') from None
    if stored != inputs:
        changed = sorted(k for k in inputs if stored.get(k) != inputs[k])
        raise InvalidParameter('--resume', f'the sweep in {args.out} had other inputs '
                                           f'({", ".join(changed)})')
    return chunk


def open_dataset(args, inputs, count, chunk):
    """
    Make ``--out`` ready; return (chunk size, the indices of the chunks still to run).

    Checks it as :func:`check_dataset` does; a new sweep writes its
    manifest with ``chunk``, a resumed one keeps the manifest's.
    """
    stored = check_dataset(args, inputs)
    os.makedirs(args.out, exist_ok=True)
    if stored is None:
        document = json.dumps({'inputs': inputs, 'chunk': chunk}, indent=1)
        write_atomically(os.path.join(args.out, MANIFEST), lambda stream: stream.write(document))
    else:
        chunk = stored
    return chunk, pending_chunks(args.out, count, chunk)
