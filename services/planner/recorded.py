"""The "next view" of a recorded scan: no view is planned (``recompose scan-file``).

A recording's views come in the order they were taken: the planner still recomposes after each
one, but asks for the next by an in-place goal at the camera's pose (the file camera hands out
the recording's next view whatever the goal), until capture reports the recording's last view.
"""

from __future__ import annotations

import numpy as np

from services.planner.decision import Decision, NBVConfig, PlanningInput, ViewGoal
from services.planner.navigation import GridPath


def recorded_next_view(inputs: PlanningInput, config: NBVConfig) -> Decision:
    """An in-place goal where the robot (the camera) is: "whatever the recording shows next"."""
    robot = inputs.navigator.robot
    here = np.array([robot.x, robot.y])
    return Decision(goal=ViewGoal(target=robot, path=GridPath(np.zeros((0, 2)), 0.0), reason="recording",
                                  focus_xy=here, in_place=True))
