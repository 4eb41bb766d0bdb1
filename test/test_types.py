"""The type hints, checked by mypy as ``colcon test`` runs the ament linters."""

import importlib
import pkgutil
import subprocess
import sys

from conftest import REPO
import pytest

# The packages whose public functions carry full type hints, checked with the
# settings of setup.cfg's [mypy]: every module of them, found in the source
# tree, so that a new module is checked from its first commit. What they import
# from the rest of the package (nodes, tools) is followed silently.
TYPED_PACKAGES = ('core', 'can', 'bag', 'peers')
# Modules of those packages left out of the check, each with why: none.
UNTYPED_MODULES: dict[str, str] = {}
TYPED_MODULES = tuple(sorted(
    path.relative_to(REPO).as_posix()
    for package in TYPED_PACKAGES for path in (REPO / 'musculo_ros' / package).rglob('*.py')
    if path.relative_to(REPO).as_posix() not in UNTYPED_MODULES))


def mypy(*paths):
    """Run mypy with the package's settings on ``paths``; return (exit status, its lines)."""
    done = subprocess.run([sys.executable, '-m', 'mypy', '--config-file',
                           str(REPO / 'setup.cfg'), *map(str, paths)],
                          cwd=REPO, capture_output=True, text=True, timeout=600)
    return done.returncode, (done.stdout + done.stderr).strip()


@pytest.mark.linter
def test_the_typed_modules_type_check():
    status, lines = mypy(*TYPED_MODULES)
    assert status == 0, f'mypy found type errors:\n{lines}'


def test_every_module_of_the_typed_packages_is_checked_or_excluded_with_a_reason():
    # The package as installed (what the tests import) against the list from the
    # source tree: each module is checked, or excluded with a reason, never both.
    installed = {f'musculo_ros/{package}/{info.name}.py'
                 for package in TYPED_PACKAGES
                 for info in pkgutil.iter_modules(
                     importlib.import_module(f'musculo_ros.{package}').__path__)}
    assert installed, 'no module found in the typed packages'
    assert installed <= set(TYPED_MODULES) | set(UNTYPED_MODULES)
    assert not set(TYPED_MODULES) & set(UNTYPED_MODULES)
    assert all(reason and (REPO / module).is_file() for module, reason in UNTYPED_MODULES.items())


@pytest.mark.linter
def test_the_settings_refuse_a_function_without_hints(tmp_path):
    # The check above is only as strict as setup.cfg: an unannotated
    # function and a wrong return type must each be an error under it.
    module = tmp_path / 'untyped.py'
    module.write_text('def half(x):\n    return x / 2\n\n\n'
                      'def name() -> int:\n    return "theta"\n')
    status, lines = mypy(module)
    assert status == 1, lines
    assert 'untyped.py:1: error: Function is missing a type annotation' in lines
    assert 'untyped.py:6: error: Incompatible return value type' in lines
