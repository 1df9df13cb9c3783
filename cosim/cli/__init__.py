"""The ``ftcekf`` command line: the group (:mod:`cosim.cli.group`) and the modules that
register their commands on it.  Nothing outside cosim/cli/ imports this package.

Exit codes: 0 done, 1 the flight ended early or an internal failure, 2 bad input.
"""
from cosim.cli.group import COMMAND_MODULES, main

# which module registers which command: imported when the command is asked for
COMMAND_MODULES.update({
    "build": "flights", "run": "flights", "reproduce": "flights", "report": "flights",
    "export-ssp": "interop", "estimate": "interop",
    "tune": "tune",
    "campaign": "campaign", "campaign-report": "campaign",
    "clean": "clean",
    "calibrate": "calibrate", "static-log": "calibrate",
})

__all__ = ["main"]
