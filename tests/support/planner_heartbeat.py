"""The planner's heartbeat alone, as a process to kill: the runtime's real ``Service.beat`` under
the planner's name, without its scan loop (which needs a catalog and expert workers).

    python tests/support/planner_heartbeat.py --connect tcp/127.0.0.1:PORT --robot r1 --scan s1
"""

from __future__ import annotations

import argparse

from common import keys
from common.config import DeploymentConfig, TransportConfig
from common.runtime import Service
from common.service_process import exit_process, run_service


class PlannerHeartbeat(Service):
    name = "planner"

    def configure(self) -> None:
        self.beat(keys.PLANNER_HEARTBEAT, 0.1)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--connect", required=True)
    parser.add_argument("--robot", required=True)
    parser.add_argument("--scan", required=True)
    args = parser.parse_args()
    deployment = DeploymentConfig(robot=args.robot, scan=args.scan, transport=TransportConfig(connect=[args.connect]))
    exit_process(run_service(PlannerHeartbeat(deployment)))


if __name__ == "__main__":
    main()
