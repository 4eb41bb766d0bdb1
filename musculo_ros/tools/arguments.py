"""
The command line parser of every tool: a usage error is one line, exit status 2.

argparse prints the usage and then ``<prog>: error: <message>``; the
package promises one line for refused input, as its nodes and its tools'
own checks give it. ``--help`` still prints the usage and the options.
"""

import argparse


class OneLineParser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are ``<tool>: error: <message>`` and exit status 2."""

    def error(self, message: str):
        # The tool's name, also for a prog such as 'python -m musculo_ros.tools.figures'.
        tool = self.prog.split()[-1].rpartition('.')[2]
        self.exit(2, f'{tool}: error: {message}\n')
