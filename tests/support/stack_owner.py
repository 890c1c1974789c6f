"""A process that owns a one-service stack the way ``recompose demo`` does, for the launcher tests.

It prints its services' pids as one JSON line once they are up, then waits; SIGTERM becomes
:class:`services.app.launcher.Interrupted`, the stack stops, and it exits 128 + the signal.
"""

from __future__ import annotations

import json
import sys
import threading

from common.config import DeploymentConfig
from services.app.launcher import Interrupted, ServiceSpec, Stack, raise_on_termination


def main() -> None:
    raise_on_termination()
    try:
        with Stack(DeploymentConfig(robot="r1", scan="s1"), [ServiceSpec("stack_services:GoalEcho")]) as stack:
            print(json.dumps(stack.pids()), flush=True)
            threading.Event().wait()
    except Interrupted as exc:
        print(exc, flush=True)
        sys.exit(128 + exc.signum)


if __name__ == "__main__":
    main()
