"""What every procan_ros node shares: parameter declaration with descriptors and start-up
validation, sim-time stamps, and the Jazzy shutdown pattern (SIGINT/SIGTERM -> final work in
``finally`` -> destroy -> try_shutdown)."""
from __future__ import annotations

import importlib
import math
import signal
import sys
from typing import Callable, Optional

import rclpy
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions


class ParameterError(ValueError):
    """A parameter is invalid; the message names it. Nodes exit with status 2.

    ``ParameterError("text")`` or ``ParameterError(name, problem)`` -> "parameter 'name': problem".
    """

    def __init__(self, name_or_message: str, problem: Optional[str] = None):
        text = name_or_message if problem is None else f"parameter '{name_or_message}': {problem}"
        super().__init__(text)
        self.name = name_or_message if problem is not None else None


class StopFlag:
    """SIGINT/SIGTERM set a flag that a spin loop checks (for nodes that must not be interrupted
    inside a write, like the recorder)."""

    def __init__(self):
        self.requested = False
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._handle)

    def _handle(self, signum, frame) -> None:
        self.requested = True


def declare(node: Node, name: str, default, description: str, read_only: bool = True):
    """Declare a parameter with a descriptor and return its value, checked against the default's
    type (an integer is accepted for a float). A wrong type is a ParameterError naming it."""
    numeric = isinstance(default, float)
    try:
        node.declare_parameter(name, default, ParameterDescriptor(
            description=description, read_only=read_only, dynamic_typing=numeric))
    except (InvalidParameterTypeException, InvalidParameterValueException) as exc:
        raise ParameterError(f"parameter '{name}': {exc}") from None
    value = node.get_parameter(name).value
    if numeric:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ParameterError(f"parameter '{name}' must be a number, got {value!r}")
        return float(value)
    if default is not None and type(value) is not type(default):
        raise ParameterError(f"parameter '{name}' must be a {type(default).__name__}, got {value!r}")
    return value


def positive(name: str, value, allow_zero: bool = False) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ParameterError(f"parameter '{name}' must be a number, got {value!r}") from None
    if not math.isfinite(v) or v < 0 or (v == 0 and not allow_zero):
        raise ParameterError(f"parameter '{name}' must be {'>= 0' if allow_zero else '> 0'}, got {value!r}")
    return v


def probability(name: str, value) -> float:
    v = positive(name, value, allow_zero=True)
    if v > 1:
        raise ParameterError(f"parameter '{name}' must be within [0, 1], got {value!r}")
    return v


def message_class(msgtype: str):
    """'sensor_msgs/msg/JointState' -> the rclpy message class, or None when it is not installed."""
    try:
        pkg, kind, name = msgtype.split("/")
        return getattr(importlib.import_module(f"{pkg}.{kind}"), name)
    except (ValueError, ImportError, AttributeError):
        return None


def stamp_from_seconds(t: float):
    from builtin_interfaces.msg import Time
    sec = int(math.floor(t))
    return Time(sec=sec, nanosec=int(round((t - sec) * 1e9)) % 1_000_000_000)


def seconds_from_stamp(stamp) -> float:
    return stamp.sec + stamp.nanosec * 1e-9


def run(make_node: Callable[[], Node], args=None, loop: Optional[Callable[[Node], None]] = None,
        on_shutdown: Optional[Callable[[Node], None]] = None) -> int:
    """Run a node until SIGINT/SIGTERM. ``loop(node)`` replaces spinning when given (it must
    return when ``rclpy.ok()`` turns false). ``on_shutdown`` may still publish (context valid)."""
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    # SIGINT and SIGTERM stop the node (a shell may have started us with SIGINT ignored)
    previous_int = signal.signal(signal.SIGINT, _raise_interrupt)
    previous = signal.signal(signal.SIGTERM, _raise_interrupt)
    _STOP["requested"] = False
    node = None
    code = 0
    try:
        node = make_node()
        check_overrides(node)
        if loop is not None:
            loop(node)
        else:
            while rclpy.ok():
                rclpy.spin_once(node, timeout_sec=0.1)
    except KeyboardInterrupt:
        pass
    except RuntimeError:
        # a signal that lands inside rclpy's C++ take() surfaces as a RuntimeError: a stop, not a crash
        if not _STOP["requested"]:
            raise
    except ParameterError as exc:
        print(f"[ERROR] {exc}", file=sys.stderr)
        code = 2
    finally:
        if node is not None:
            if on_shutdown is not None:
                try:
                    on_shutdown(node)
                except Exception as exc:  # keep shutting down
                    print(f"[WARN] shutdown hook failed: {exc}", file=sys.stderr)
            node.destroy_node()
        rclpy.try_shutdown()
        signal.signal(signal.SIGTERM, previous)
        signal.signal(signal.SIGINT, previous_int)
    return code


def check_overrides(node: Node) -> None:
    """A parameter given on the command line or in a params file that the node never declared is
    a typo: fail instead of ignoring it (rclpy ignores undeclared overrides)."""
    given = set(getattr(node, "_parameter_overrides", {}) or {})
    unknown = sorted(name for name in given if not node.has_parameter(name))
    if unknown:
        raise ParameterError(f"unknown parameter(s) for node '{node.get_name()}': {', '.join(unknown)}")


_STOP = {"requested": False}


def _raise_interrupt(*_):
    _STOP["requested"] = True
    raise KeyboardInterrupt
