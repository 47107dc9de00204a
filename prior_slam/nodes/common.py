"""What every prior_slam node shares: the main() shape, declared parameters, fault logging."""
from __future__ import annotations

import sys
import time
import types
from collections.abc import Callable, Sequence
from typing import Any

from prior_slam.errors import ConfigError
from prior_slam.rosenv import ensure_localhost_discovery


class FaultLog:
    """Logs each kind of fault at most once per ``interval`` seconds, with a count of repeats."""

    def __init__(self, logger: Any, interval: float = 5.0) -> None:
        self._logger = logger
        self._interval = interval
        self._last: dict[str, float] = {}
        self._suppressed: dict[str, int] = {}
        self.counts: dict[str, int] = {}

    def report(self, kind: str, message: str, level: str = 'error') -> None:
        self.counts[kind] = self.counts.get(kind, 0) + 1
        now = time.monotonic()
        last = self._last.get(kind)
        if last is not None and now - last < self._interval:
            self._suppressed[kind] = self._suppressed.get(kind, 0) + 1
            return
        repeats = self._suppressed.pop(kind, 0)
        suffix = (f' ({repeats} more since the last report, {now - last:.0f} s ago)'
                  if repeats and last is not None else '')
        self._last[kind] = now
        text = f'{message}{suffix}'
        # rclpy refuses two severities from one call site, so each level has its own line.
        if level == 'error':
            self._logger.error(text)
        elif level == 'warning' or level == 'warn':
            self._logger.warning(text)
        elif level == 'info':
            self._logger.info(text)
        else:
            self._logger.debug(text)


    def summary(self) -> str:
        """One line of every kind of fault and how often it came ('' when none), for the end
        of a run: the throttled log leaves the last repeats of each kind uncounted."""
        return ', '.join(f'{kind} {n}' for kind, n in sorted(self.counts.items()))


def widen(param: Any, default: Any) -> Any:
    """``param`` as a double (array) when it holds integers and ``default`` is a float (list).

    rclpy refuses ``-p initial_pose:=[1, 2, 0]`` or ``map_update_interval:=5`` for a double
    parameter (type INTEGER_ARRAY, expecting DOUBLE_ARRAY); a whole number is a valid double.
    """
    from rclpy.parameter import Parameter

    value, kind = param.value, param.type_
    if isinstance(default, float) and kind == Parameter.Type.INTEGER:
        return Parameter(param.name, Parameter.Type.DOUBLE, float(value))
    if (isinstance(default, list) and default and all(isinstance(v, float) for v in default)
            and kind == Parameter.Type.INTEGER_ARRAY):
        return Parameter(param.name, Parameter.Type.DOUBLE_ARRAY, [float(v) for v in value])
    return param


def widen_live_sets(node: Any) -> None:
    """Let live sets (``ros2 param set``) give whole numbers for double parameters too."""

    def _pre(params: list[Any]) -> list[Any]:
        out = []
        for prm in params:
            if node.has_parameter(prm.name):
                out.append(widen(prm, node.get_parameter(prm.name).value))
            else:
                out.append(prm)
        return out

    node.add_pre_set_parameters_callback(_pre)


def declare(node: Any, name: str, default: Any, description: str,
            lo: float | None = None, hi: float | None = None,
            choices: Sequence[str] | None = None, read_only: bool = False) -> Any:
    """Declare a parameter with a description and, for numbers, an inclusive range.

    A value outside the range is refused by rclpy: at declaration (start-up) it raises
    InvalidParameterValueException, on a live set the result is unsuccessful and the old value
    stays. ``choices`` are enforced by :func:`add_choice_validator`.
    """
    from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor

    overrides = getattr(node, '_parameter_overrides', None)
    if overrides and name in overrides:
        overrides[name] = widen(overrides[name], default)
    desc = ParameterDescriptor(description=description, read_only=read_only)
    if choices:
        desc.additional_constraints = f'one of: {", ".join(choices)}'
    if lo is not None and hi is not None:
        if isinstance(default, bool):
            pass
        elif isinstance(default, int):
            desc.integer_range = [IntegerRange(from_value=int(lo), to_value=int(hi), step=1)]
        elif isinstance(default, float):
            desc.floating_point_range = [FloatingPointRange(from_value=float(lo),
                                                            to_value=float(hi), step=0.0)]
    value = node.declare_parameter(name, default, desc).value
    if value is None:
        # `-p initial_pose:=[]` gives a parameter without a value (rclpy's NOT_SET)
        msg = (f'parameter {name!r} has no value (an empty list?); give one like '
               f'{default!r}')
        raise ConfigError(msg)
    return value


# What rclpy declares on every node (time_source.py, type_description_service.py): a
# parameter file or `-p` may set them on any node.
ROS_PARAMETERS = ('use_sim_time', 'start_type_description_service')


class _DeclarationRecorder:
    """Stands in for a node while its declaring code runs: it notes each name declared and
    hands the default back as the value, so nothing is started."""

    def __init__(self) -> None:
        self.names: list[str] = []

    def declare_parameter(self, name: str, value: Any = None, descriptor: Any = None,
                          ignore_override: bool = False) -> Any:
        self.names.append(name)
        return types.SimpleNamespace(value=value)


def declared_names(declare_all: Callable[[Any], Any]) -> tuple[str, ...]:
    """The parameter names ``declare_all(node)`` declares (a node's own declaring code, run
    on a stand-in, so the names have one source: the declarations)."""
    recorder = _DeclarationRecorder()
    declare_all(recorder)
    return tuple(recorder.names)


def add_choice_validator(node: Any, choices: dict[str, Sequence[str]],
                         extra: Callable[[dict[str, Any]], str | None] | None = None) -> None:
    """Refuse live sets of string parameters outside their choices (and any ``extra`` check).

    ``extra`` receives {name: new value} for the parameters being set and returns an error
    string to refuse them, or None.
    """
    from rcl_interfaces.msg import SetParametersResult

    def _check(params: list[Any]) -> Any:
        new = {p.name: p.value for p in params}
        for name, allowed in choices.items():
            if name in new and new[name] not in allowed:
                return SetParametersResult(
                    successful=False,
                    reason=f'parameter {name!r} must be one of {list(allowed)}, got {new[name]!r}')
        if extra is not None:
            reason = extra(new)
            if reason:
                return SetParametersResult(successful=False, reason=reason)
        return SetParametersResult(successful=True)

    node.add_on_set_parameters_callback(_check)


def check_choice(name: str, value: str, allowed: Sequence[str]) -> None:
    from prior_slam.errors import ConfigError

    if value not in allowed:
        msg = f'parameter {name!r} must be one of {list(allowed)}, got {value!r}'
        raise ConfigError(msg)


def run_node(factory: Callable[[], Any], args: Sequence[str] | None = None) -> int:
    """init, build the node, spin until Ctrl-C / SIGTERM / shutdown, clean up; exit code.

    A node that cannot start (bad parameter, unreadable file) prints one line and returns 2.
    A node may define ``on_shutdown()`` (save the map, ...); it runs before the node is destroyed.
    """
    interrupted = _note_sigint()   # before importing rclpy: a Ctrl-C meanwhile is kept
    import rclpy
    from rclpy.exceptions import InvalidParameterValueException, ParameterException
    from rclpy.executors import ExternalShutdownException
    from rclpy.signals import SignalHandlerOptions, install_signal_handlers

    from prior_slam.errors import PriorSlamError

    ensure_localhost_discovery()
    quiet_half_built_tasks()
    if interrupted:
        return 0   # stopped while starting: nothing to save or tear down
    try:
        # rclpy's signal handlers only once the node is built: a Ctrl-C while it is built is
        # recorded (and ends it before it spins) instead of shutting the context down under
        # the construction (rcl "node implementation is invalid" warnings, a failed publish)
        rclpy.init(args=list(sys.argv if args is None else args),
                   signal_handler_options=SignalHandlerOptions.NO)
    except _rcl_error() as err:  # a missing or malformed --params-file, a bad --ros-args
        name = sys.argv[0].rsplit('/', 1)[-1] or 'node'
        print(f'{name}: error: {rcl_reason(err)}', file=sys.stderr)
        return 2
    node = None
    code = 0
    try:
        node = factory()
        if not interrupted:
            install_signal_handlers(SignalHandlerOptions.ALL)
            _spin(node, interrupted)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RuntimeError:
        # A signal that shuts the context down while the executor takes a message makes
        # rclpy's take raise (pybind11 "Unable to convert call argument"); that is a shutdown.
        # rclpy shuts the context down on its own signal thread, and the take can fail while
        # the middleware is still closing, before the context reads as shut down: give that
        # thread a bounded moment to finish before calling the error a fault.
        if not shut_down_within(rclpy.ok, SHUTDOWN_GRACE_S):
            raise
    except (PriorSlamError, InvalidParameterValueException, ParameterException, OSError) as err:
        name = getattr(node, 'get_name', lambda: sys.argv[0].rsplit('/', 1)[-1])()
        print(f'{name}: error: {" ".join(str(err).split())}', file=sys.stderr)
        code = 2
    finally:
        # Once rclpy has shut down, its SIGINT handler is gone and a further Ctrl-C (bringup
        # forwards one when a player ends on its own) would raise KeyboardInterrupt in the
        # middle of saving or destroying. Cleanup is short and must finish: ignore SIGINT
        # until it has (SIGTERM and SIGKILL still end the process).
        previous = _ignore_sigint()
        try:
            if node is not None:
                hook = getattr(node, 'on_shutdown', None)
                if hook is not None:
                    try:
                        hook()
                    except Exception as err:  # noqa: BLE001 (shutdown must finish)
                        print(f'{node.get_name()}: error during shutdown: {err}',
                              file=sys.stderr)
                        code = code or 1
                summary = getattr(node, 'run_summary', lambda: '')()
                if summary:
                    print(f'{node.get_name()}: {summary}', flush=True)
                faults = getattr(node, 'faults', None)
                if isinstance(faults, FaultLog) and faults.summary():
                    print(f'{node.get_name()}: messages dropped or waited on during the run, '
                          f'by kind: {faults.summary()}', file=sys.stderr)
                node.destroy_node()
            rclpy.try_shutdown()
        finally:
            _restore_sigint(previous)
    return code


SHUTDOWN_GRACE_S = 3.0
# rclpy.spin waits without a timeout. Its Ctrl-C handler wakes the wait and shuts the context
# down from another thread; when the executor woke, found the context still up and waited again
# before the shutdown landed, nothing woke it any more (1 in 40-60 Ctrl-Cs under load: a node
# that never stopped). Waiting at most this long, the loop sees the shutdown within it.
SPIN_POLL_S = 0.25


def _spin(node: Any, interrupted: list[int]) -> None:
    """rclpy.spin(node), but each wait bounded by SPIN_POLL_S, and ending on a recorded Ctrl-C
    too (``interrupted``, from _note_sigint) or when the context shuts down."""
    import rclpy

    executor = rclpy.get_global_executor()
    executor.add_node(node)
    try:
        while executor.context.ok() and not interrupted:
            executor.spin_once(timeout_sec=SPIN_POLL_S)
    finally:
        executor.remove_node(node)


def take_message(subscription: Any, with_info: bool = False) -> Any | None:
    """The oldest message waiting in ``subscription``'s queue, taken now as the executor takes
    it, without running the callback; None when none waits (or the subscription is going).
    With ``with_info``, (message, message info) as a callback with two arguments gets them.

    rclpy's executor takes one message per subscription each time it waits: while one callback
    after another runs long, a fast topic's queue fills and its oldest messages are lost. A
    callback that needs that topic's messages takes them itself.
    """
    from rclpy.exceptions import InvalidHandle

    try:
        with subscription.handle:
            taken = subscription.handle.take_message(subscription.msg_type, subscription.raw)
    except InvalidHandle:
        return None
    if taken is None:
        return None
    return (taken[0], taken[1]) if with_info else taken[0]


def quiet_half_built_tasks() -> None:
    """Keep rclpy's half-built tasks from printing a traceback at exit.

    Ctrl-C raises KeyboardInterrupt wherever the main thread is; when that is inside
    rclpy.task.Task.__init__, the half-built task's ``__del__`` later fails on a missing
    attribute, and Python prints "Exception ignored in: Future.__del__ ... AttributeError" as
    the node exits cleanly. Only that one case is silenced.
    """
    previous = sys.unraisablehook

    def hook(unraisable: Any) -> None:
        where = unraisable.object
        if (isinstance(unraisable.exc_value, AttributeError)
                and getattr(where, '__module__', '') == 'rclpy.task'
                and getattr(where, '__qualname__', '').endswith('.__del__')):
            return
        previous(unraisable)

    if getattr(previous, '_prior_slam_quiet', False):
        return
    hook._prior_slam_quiet = True  # type: ignore[attr-defined]
    sys.unraisablehook = hook


def shut_down_within(ok: Callable[[], bool], seconds: float) -> bool:
    """True once ``ok()`` (a context's) reads False, False if it is still True after ``seconds``."""
    deadline = time.monotonic() + seconds
    while ok():
        if time.monotonic() >= deadline:
            return False
        time.sleep(0.01)
    return True


def _note_sigint() -> list[int]:
    """Ctrl-C recorded instead of raised: the list it returns gets the signal's number.

    rclpy's own handler shuts the context down (spin then ends) and passes the signal on to
    Python's; Python's default raised KeyboardInterrupt wherever the main thread was, inside
    rclpy's executor too, which could leave a task half built or the node unable to stop (seen
    in CI rehearsals). A Ctrl-C before rclpy's handler is installed is kept here and ends the
    node before it spins. Under bringup (:mod:`prior_slam.nodes.entry`) the list is the one
    SIGINT has been recorded in since the process started.
    """
    import signal
    import threading

    from prior_slam.nodes.entry import held_sigint

    held = held_sigint()   # started by bringup: SIGINT recorded since the process began
    if held is not None:
        return held
    got: list[int] = []
    if (threading.current_thread() is threading.main_thread()
            and signal.getsignal(signal.SIGINT) is not signal.SIG_IGN):   # as started
        signal.signal(signal.SIGINT, lambda signum, _frame: got.append(signum))
    return got


def _ignore_sigint() -> Any:
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        return None
    return signal.signal(signal.SIGINT, signal.SIG_IGN)


def _restore_sigint(previous: Any) -> None:
    import signal

    if previous is not None:
        signal.signal(signal.SIGINT, previous)


def _rcl_error() -> type[Exception]:
    from rclpy.impl.implementation_singleton import rclpy_implementation

    return rclpy_implementation.RCLError  # type: ignore[no-any-return]


def rcl_reason(err: Exception) -> str:
    """rcl's error text without its C source locations (', at /project/src/parse.c:782')."""
    text = str(err).splitlines()[0] if str(err) else type(err).__name__
    return text.split(', at /', 1)[0]
