"""
The results file the benchmarks write: ``bench/results.json``.

One top-level section per benchmark (``model``, ``sim_rig``,
``closed_loop_load``, ``encoder_driver``), each replaced whole by the benchmark that owns it
and the others kept as they were. Every section holds ``machine`` (see
:func:`machine.machine_info`), ``date`` (ISO 8601, UTC: when the
measurement started), ``settings`` (what the run was asked to do) and the
figures, each with its unit at the end of its key (``_ms``, ``_hz``,
``_percent_of_core``...). ``bench/readme_tables.py`` turns the file into
the tables of ``docs/performance.md``.
"""

import json
import math
import os
import tempfile

from machine import refuse_uncommitted_tree

DEFAULT_PATH = os.path.join(os.path.dirname(os.path.abspath(__file__)), 'results.json')


def plain(value):
    """Return ``value`` fit for JSON: numpy scalars as numbers, tuples as lists, NaN as None."""
    if isinstance(value, dict):
        return {str(key): plain(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [plain(item) for item in value]
    if hasattr(value, 'item') and callable(value.item):  # numpy scalar
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def read_results(path=DEFAULT_PATH):
    """Return the results file as a dict ({} when it does not exist)."""
    try:
        with open(path) as stream:
            return json.load(stream)
    except FileNotFoundError:
        return {}


def check_source_tree(path=DEFAULT_PATH):
    """
    Refuse (exit status 2, one line) to write the committed results file from a changed tree.

    Called by every benchmark before it measures, so that a refusal costs no
    run; :func:`write_section` asks again before it writes. Another
    ``path`` (a check run into a scratch file) is never refused.
    """
    if os.path.abspath(path) == DEFAULT_PATH:
        refuse_uncommitted_tree('bench/results.json')


def write_section(name, section, path=DEFAULT_PATH):
    """
    Replace section ``name`` of the results file with ``section``; keep the others.

    The file is written to a temporary file beside it and renamed over it,
    so that a reader never sees half of it.
    """
    check_source_tree(path)
    results = read_results(path)
    results[name] = plain(section)
    directory = os.path.dirname(os.path.abspath(path))
    os.makedirs(directory, exist_ok=True)
    handle, temporary = tempfile.mkstemp(prefix='.results-', suffix='.json', dir=directory)
    try:
        with os.fdopen(handle, 'w') as stream:
            json.dump(results, stream, indent=2, sort_keys=False)
            stream.write('\n')
        os.chmod(temporary, 0o644)
        os.replace(temporary, path)
    except BaseException:
        os.unlink(temporary)
        raise
    return path
