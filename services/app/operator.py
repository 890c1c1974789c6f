"""The operator's side of ``recompose scan start|pause|resume|stop`` (docs/operator.md).

A client, not a service: it sends one OperatorCommand to a robot's capture and planner and waits
for capture's OperatorState that answers it (by the command's id), so the operator learns whether
the command took and what still holds the base.
"""

from __future__ import annotations

import threading
import time
import uuid

import zenoh

from common import keys
from common.codec import MessageError, decode
from common.messages import OperatorCommand, OperatorState
from common.transport import Publisher

RESEND_S = 1.0
"""A command not answered within this many seconds is sent again (it may have gone out before the
router knew capture's subscription), seconds."""


class NoAnswer(RuntimeError):
    """No capture of that robot answered the command in time."""


def send_command(session: zenoh.Session, robot: str, command: str, reason: str = "",
                 timeout_s: float = 5.0) -> OperatorState:
    """Send ``command`` to ``robot`` (again every :data:`RESEND_S` until answered) and return capture's answer; :class:`NoAnswer` when none came
    within ``timeout_s`` (no capture of that robot on this router, or the ACL denies this client)."""
    order = OperatorCommand(command=command, reason=reason, id=uuid.uuid4().hex)
    answers: list[OperatorState] = []
    answered = threading.Event()

    def on_state(sample: zenoh.Sample) -> None:
        try:
            state = decode(sample.payload.to_bytes(), OperatorState)
        except MessageError:
            return  # not an answer of ours; the wait ends on ours or on the timeout
        if state.answered_id == order.id:
            answers.append(state)
            answered.set()

    subscriber = session.declare_subscriber(keys.topic(robot, keys.OPERATOR_STATE), on_state)
    publisher = Publisher(session, keys.topic(robot, keys.OPERATOR_COMMAND), robot, "", control=True)
    deadline = time.monotonic() + timeout_s
    try:
        publisher.put(order)
        while not answered.wait(min(RESEND_S, max(deadline - time.monotonic(), 0.0))) and time.monotonic() < deadline:
            publisher.put(order)  # every command is idempotent: sent again until answered
        if not answered.is_set():
            raise NoAnswer(f"no capture of robot {robot!r} answered {command!r} within {timeout_s:g} s "
                           "(is it running and connected to this router, and may this identity command it?)")
        return answers[0]
    finally:
        publisher.undeclare()
        subscriber.undeclare()
