"""Test-only: end a node started as a subprocess together with the test's own probe node."""
from __future__ import annotations

import subprocess

import rclpy


def stop_node(proc: subprocess.Popen, executor, node, context, timeout: float = 20.0) -> str:
    """SIGINT ``proc`` if it still runs and return its output; then shut the probe's executor,
    node and context down. The caller asserts on ``proc.returncode`` and the output."""
    try:
        if proc.poll() is None:
            proc.send_signal(2)
        return proc.communicate(timeout=timeout)[0]
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
