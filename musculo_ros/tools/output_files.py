"""
The files the tools write: checked before any work starts, and written whole or not at all.

:func:`check_output_file` and :func:`check_output_directory` refuse, with
one line naming the option, a path that could not be written, before a
tool spends minutes on what it would write there. :func:`write_atomically`
writes a file through a temporary file in the same directory, renamed into
place once complete: a reader, a crash or a full disk never sees or leaves
half a file under the name asked for. :func:`json_text` is the JSON the
tools print or write: strict (no NaN or infinity, which JSON has not), or
an error that names the field. No ROS.
"""

import json
import math
import os
import tempfile

from musculo_ros.core.errors import InvalidParameter


def check_output_file(option, path, overwrite=True):
    """
    Refuse (:class:`InvalidParameter` of ``option``) a file ``path`` that cannot be written.

    Its directory must exist and be writable, and ``path`` must not be a
    directory; with ``overwrite`` False it must not exist at all.
    """
    path = os.fspath(path)
    if os.path.isdir(path):
        raise InvalidParameter(option, f'{path} is a directory')
    if not overwrite and os.path.lexists(path):
        raise InvalidParameter(option, f'{path} exists: not overwritten')
    directory = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(directory):
        raise InvalidParameter(option, f'cannot write {path}: no directory {directory}')
    if not os.access(directory, os.W_OK | os.X_OK):
        raise InvalidParameter(option, f'cannot write {path}: {directory} is not writable')


def check_output_directory(option, path):
    """
    Refuse (:class:`InvalidParameter` of ``option``) a directory ``path`` that cannot be written.

    An existing ``path`` must be a writable directory; a new one must be
    creatable: its nearest existing ancestor a writable directory.
    """
    path = os.fspath(path)
    if os.path.exists(path):
        if not os.path.isdir(path):
            raise InvalidParameter(option, f'{path} exists and is not a directory')
        if not os.access(path, os.W_OK | os.X_OK):
            raise InvalidParameter(option, f'cannot write into {path}: not writable')
        return
    ancestor = os.path.dirname(os.path.abspath(path))
    while not os.path.exists(ancestor):
        ancestor = os.path.dirname(ancestor)
    if not os.path.isdir(ancestor):
        raise InvalidParameter(option, f'cannot create {path}: {ancestor} is not a directory')
    if not os.access(ancestor, os.W_OK | os.X_OK):
        raise InvalidParameter(option, f'cannot create {path}: {ancestor} is not writable')


def write_atomically(path, write, binary=False, overwrite=True, check=None):
    """
    Write the file ``path`` with ``write(stream)``, whole or not at all; return ``path``.

    ``write`` fills a temporary file in the same directory (text in UTF-8,
    or bytes with ``binary``), which is then renamed to ``path``: on any
    error nothing is left under either name, and an existing ``path`` is
    replaced only by a complete file. With ``overwrite`` False an existing
    ``path`` is never replaced (FileExistsError), even one created while
    ``write`` ran. ``check(temporary_path)``, if given, may raise to refuse
    the written content before it takes the name. Raises OSError as the
    file system does.
    """
    path = os.fspath(path)
    directory = os.path.dirname(os.path.abspath(path))
    descriptor, temporary = tempfile.mkstemp(dir=directory,
                                             prefix=f'.{os.path.basename(path)}.',
                                             suffix='.part')
    try:
        with os.fdopen(descriptor, 'wb' if binary else 'w',
                       **({} if binary else {'encoding': 'utf-8'})) as stream:
            write(stream)
            stream.flush()
            os.fsync(stream.fileno())
        # mkstemp makes the file private (0600); give it the mode open() would.
        os.chmod(temporary, 0o666 & ~_umask())
        if check is not None:
            check(temporary)
        if overwrite:
            os.replace(temporary, path)
        else:
            # A hard link fails where the name exists: no moment without a check.
            os.link(temporary, path)
            os.unlink(temporary)
    except BaseException:
        try:
            os.unlink(temporary)
        except FileNotFoundError:
            pass
        raise
    return path


def _umask():
    # Read by setting it: the tools create no files from other threads meanwhile.
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


class NotJsonNumber(ValueError):
    """A document holds a number that JSON cannot (NaN or an infinity); names where."""


def json_text(document, **options):
    """
    Return ``document`` as strict JSON text (``json.dumps`` options ``options``).

    Raises :class:`NotJsonNumber`, naming the field (``model.rms_deviation_rad``),
    where a float is NaN or infinite: such a file would not be JSON.
    """
    try:
        return json.dumps(document, allow_nan=False, **options)
    except ValueError:
        where = _non_finite(document)
        if where is None:
            raise
        raise NotJsonNumber(f'{where} is not a finite number, which JSON cannot hold') \
            from None


def _non_finite(value, where=''):
    if isinstance(value, float):
        return None if math.isfinite(value) else (where or 'the document')
    if isinstance(value, dict):
        items = ((f'{where}.{key}' if where else str(key), item) for key, item in value.items())
    elif isinstance(value, (list, tuple)):
        items = (((f'{where}[{index}]'), item) for index, item in enumerate(value))
    else:
        return None
    for name, item in items:
        found = _non_finite(item, name)
        if found is not None:
            return found
    return None
