"""The check of conftest.py: a test that starts a NodeProcess carries the marker."""

from conftest import NODE_PROCESSES
from musculo_ros.tools.closed_loop import NodeProcess, ros_arguments
import psutil
import pytest


def test_an_unmarked_test_that_starts_a_node_process_fails_naming_itself_and_the_marker(
        request, tmp_path):
    # This test is not marked: the harness refuses the node before it starts.
    children = {child.pid for child in psutil.Process().children(recursive=True)}
    with pytest.raises(pytest.fail.Exception) as failure:
        NodeProcess('sim_rig', ros_arguments(), log_dir=tmp_path)
    message = str(failure.value)
    assert request.node.nodeid in message
    assert f'not marked {NODE_PROCESSES}' in message
    assert len(message.splitlines()) == 1
    # Refused before anything started: no new child process, no log.
    assert {child.pid for child in psutil.Process().children(recursive=True)} <= children
    assert list(tmp_path.iterdir()) == []


@pytest.mark.node_processes
def test_a_marked_test_starts_its_node_process(tmp_path):
    node = NodeProcess('sim_rig', ros_arguments(), log_dir=tmp_path)
    assert node.stop() == 0, node.output()  # started, and stopped cleanly by SIGINT
