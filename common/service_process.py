"""One service as the whole process: signals, fatal errors, exit codes and a bounded exit.

``recompose run SERVICE`` — what every container and every launcher child runs — ends here:

- SIGTERM or SIGINT stops the service cleanly and the process exits 0: the service's loop
  finishes its current handler (its expert calls are cancelled), then its stop path runs
  (``on_stop``: capture halts the base and checkpoints, fusion checkpoints; then the session
  closes);
- an exception the service cannot survive (raised by ``configure``/``start``, a
  :class:`common.runtime.ServiceFatal`, or anything escaping the loop) runs the same stop path,
  logs one ``fatal error`` line naming it, and the process exits 1 — so a container's
  ``restart: on-failure`` and the launcher's restarts see it.

Why the exit is bounded. zenoh-python runs each Python callback (a :class:`common.rpc.WorkerPool`'s
liveliness subscriber, for one) on a non-daemon ``threading.Thread`` that ends only when its
subscriber or session is closed, and the interpreter's exit joins every non-daemon thread. A
planner whose ``configure`` raised CatalogNotFound after declaring its pools therefore never
exited, and SIGTERM could not help: its handler only asked a loop that no longer ran to stop.
The runtime now closes the session whatever happened; and in case something still holds the
process (a handler stuck in a library call, a ``session.close()`` that blocks, an atexit hook),
:func:`exit_process` gives the interpreter's shutdown a grace period and then calls
``os._exit`` with the exit code. A SIGTERM also arms faulthandler's timer at once, so even a
process whose main thread itself blocks (an expert worker once logged "stopping" and then hung
for minutes) dumps its stacks and exits 1 within about 11 s.
"""

from __future__ import annotations

import faulthandler
import logging
import os
import signal
import sys
import threading
from typing import NoReturn

from common.extras import missing_extra
from common.logs import event
from common.runtime import Service

log = logging.getLogger(__name__)

STOP_GRACE_S = 6.0
"""How long the stop path may take after SIGTERM before the process gives up on it, seconds
(with EXIT_GRACE_S, under the 10 s Docker and the launcher wait before SIGKILL)."""
EXIT_GRACE_S = 3.0
"""How long the interpreter's own shutdown may take before ``os._exit``, seconds."""


def fatal_line(service: Service, error: BaseException) -> str:
    """The one-line description of ``error`` for the ``fatal error`` log line."""
    if isinstance(error, ModuleNotFoundError):
        explained = missing_extra(error, f"recompose run {service.name}")
        if explained is not None:
            return str(explained)
    text = " ".join(str(error).split())
    return f"{type(error).__name__}: {text}" if text else type(error).__name__


def run_service(service: Service, *, stop_grace_s: float = STOP_GRACE_S) -> int:
    """Run ``service`` until SIGTERM/SIGINT or a fatal error; returns the process's exit code.

    The service's loop runs on a thread of its own so that the main thread is always free to
    take signals: a Python signal handler runs only on the main thread, between bytecodes, so a
    loop on the main thread blocked inside Zenoh (an expert call of up to a minute) would not
    see SIGTERM until that call returned. 0 when the stop path ran within ``stop_grace_s`` of the
    signal; 1 after a fatal error, or when the stop path did not finish in time.
    Call it from the main thread (it installs the SIGTERM and SIGINT handlers).
    """
    received: list[int] = []

    def on_signal(signum: int, _frame: object) -> None:
        if not received:
            # The last resort, armed first: whatever blocks from here on (this very handler, a
            # write to a full pipe, the GIL held in C), a C thread dumps every stack and exits 1.
            faulthandler.dump_traceback_later(stop_grace_s + EXIT_GRACE_S + 2.0, exit=True)
            event(log, logging.INFO, "stopping", signal=signal.Signals(signum).name)
        received.append(signum)
        service.stop()

    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, on_signal)
    failures: list[BaseException] = []

    def loop() -> None:
        try:
            service.run_forever()
        except BaseException as exc:  # reported by the main thread, as the exit code
            failures.append(exc)

    thread = threading.Thread(target=loop, name=f"{service.name}-loop", daemon=True)
    thread.start()
    while thread.is_alive() and not received:
        thread.join(0.2)
    thread.join(stop_grace_s)
    if failures:
        event(log, logging.ERROR, "fatal error", service=service.name, error=fatal_line(service, failures[0]))
        log.debug("fatal error traceback", exc_info=failures[0])
        return 1
    if thread.is_alive():
        event(log, logging.ERROR, "stop path did not finish; exiting anyway", service=service.name,
              grace_s=stop_grace_s)
        return 1
    return 0


def _exit_after(code: int, grace_s: float) -> None:
    threading.Event().wait(grace_s)
    sys.stderr.write(f"exit: shutdown still running after {grace_s:.1f} s; exiting with code {code}\n")
    sys.stderr.flush()
    os._exit(code)


def exit_process(code: int, grace_s: float = EXIT_GRACE_S) -> NoReturn:
    """Exit with ``code``: the interpreter's normal shutdown, cut short by ``os._exit(code)`` when
    it has not finished after ``grace_s`` (a non-daemon thread or an atexit hook holding it).

    The watchdog is a daemon thread, which keeps running while the interpreter joins the other
    threads and runs atexit hooks; past that point only C code runs, so faulthandler (a C thread)
    dumps every thread's stack and ends the process with 1 a little later, as a last resort.
    """
    for handler in logging.getLogger().handlers:
        handler.flush()
    sys.stdout.flush()
    sys.stderr.flush()
    threading.Thread(target=_exit_after, args=(code, grace_s), name="exit-watchdog", daemon=True).start()
    faulthandler.dump_traceback_later(grace_s + 2.0, exit=True)
    raise SystemExit(code)
