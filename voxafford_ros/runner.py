"""The ``main()`` every node shares (the Jazzy pattern of ros2/examples).

``rclpy.init`` -> build the node (a configuration error ends the process with a fatal log and
exit code 1, not a traceback) -> spin (multi-threaded when the node has callback groups that
must run in parallel) until Ctrl-C, an external shutdown, or the node's ``done()`` -> the
executor's shutdown (its threads joined) -> the node's ``close()`` -> ``destroy_node`` ->
``try_shutdown``.
"""

from __future__ import annotations

import faulthandler
import signal
from collections.abc import Callable

import rclpy
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions


def run_node(factory: Callable[[], Node], name: str, *, threads: int = 1, args=None) -> None:
    # A crash in native code (DDS, BLAS, torch) prints every thread's Python stack to stderr,
    # so a segmentation fault leaves a trace in the node's log rather than a bare exit code.
    faulthandler.enable()
    # rclpy's own signal handlers shut the context down the moment SIGINT or SIGTERM arrives,
    # and destroying a node's publishers after that can crash in the DDS layer (a large message
    # still going out). Here a signal ends the spin as KeyboardInterrupt instead, and the node is
    # destroyed while its context is still valid, before rclpy shuts down. Both handlers are
    # installed whatever the node inherited: a process started in the background of a
    # non-interactive shell (or by a parent that ignored SIGINT at that moment) inherits SIGINT
    # ignored, and Python would keep it so: then the SIGINT that launch and the supervisor stop
    # nodes with would be lost, as rclpy's own handlers would not lose it.
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    previous_sigterm = signal.signal(signal.SIGTERM, _interrupt)
    previous_sigint = signal.signal(signal.SIGINT, _interrupt)
    node = None
    executor = None
    try:
        try:
            node = factory()
        except (ValueError, OSError, RuntimeError) as exc:  # parameters, files, checkpoints
            rclpy.logging.get_logger(name).fatal(str(exc))
            raise SystemExit(1) from None
        executor = MultiThreadedExecutor(num_threads=threads)
        executor.add_node(node)
        done = getattr(node, "done", None)
        # Short waits, so that a signal (handled in Python between them) ends the spin promptly.
        while rclpy.ok() and not (done is not None and done()):
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RuntimeError:
        # A signal shuts the context down asynchronously; an executor that was just building
        # its wait set then raises RCLError ("the given context is not valid"). That is the
        # shutdown asked for, not a failure; anything else still is.
        if rclpy.ok():
            raise
    finally:
        if executor is not None:
            # Joins the executor's worker threads: one left waiting would keep the process
            # from exiting after Ctrl-C.
            if not _stop_executor(executor, timeout_s=5.0) and node is not None:
                # A callback is still running: destroying the node under it would crash the
                # process; leave the node to the process's exit.
                rclpy.logging.get_logger(name).warning(
                    "a callback was still running 5 s after shutdown; exiting without "
                    "destroying the node"
                )
                node = None
        if node is not None:
            close = getattr(node, "close", None)
            if close is not None:
                close()
            node.destroy_node()
        rclpy.try_shutdown()
        signal.signal(signal.SIGTERM, previous_sigterm)
        signal.signal(signal.SIGINT, previous_sigint)


def _interrupt(signum, frame) -> None:
    """SIGINT and SIGTERM end the node as Ctrl-C does."""
    raise KeyboardInterrupt


def _stop_executor(executor, *, timeout_s: float) -> bool:
    """Shut ``executor`` down and wait up to ``timeout_s`` for the callbacks in flight; returns
    whether they all finished.

    rclpy 7.1's ``Executor.shutdown`` returns without waiting for them (its wait is skipped once
    its own shutdown flag is set), and a MultiThreadedExecutor's pool still holds callbacks
    queued before the shutdown, which then run on a destroyed node: either crashes the process
    in native code. The queued ones are cancelled and the running ones waited for here.
    """
    executor.shutdown(timeout_sec=timeout_s)
    pool = getattr(executor, "_executor", None)  # MultiThreadedExecutor's ThreadPoolExecutor
    if pool is not None:
        pool.shutdown(wait=False, cancel_futures=True)
    tracker = getattr(executor, "_work_tracker", None)
    return tracker is None or tracker.wait(timeout_s)
