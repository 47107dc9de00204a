"""Launch-free bringup: start the prior_slam nodes (and a bag player) as supervised processes.

``ros2 launch`` is not on PyPI. :class:`Supervisor` does the part of it prior_slam needs: every
node runs as its own process (``python -c 'from prior_slam.nodes.entry import run; run(X,
module)' --ros-args --params-file config/X.yaml -p name:=value -r from:=to``), its output is
shown line by line prefixed with ``[node]``, Ctrl-C / SIGTERM are forwarded once (children run
in their own session so a terminal's Ctrl-C does not reach them twice, and start with SIGINT
blocked until they record it, so one forwarded while they import ends them without a
traceback), and if one node dies
the others are stopped and the exit code is non-zero. When the bag player ends, the nodes get
SIGINT one after another (:meth:`Supervisor.stop_all`), each given ``stop_timeout`` seconds to
save its map; then SIGTERM, then SIGKILL.

:func:`plan_bringup` turns a bringup YAML (``config/bringup.yaml``) and the command-line choices
into the list of processes; it starts nothing, so it is testable and ``--print`` can show it.
"""
from __future__ import annotations

import difflib
import functools
import importlib
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import yaml

from prior_slam.errors import ConfigError
from prior_slam.nodes.entry import block_sigint
from prior_slam.rosenv import ensure_localhost_discovery

PLAYER = 'bag_player_node'
SLAM_NODE = 'fastslam_node'


def config_dir() -> Path:
    """The package's config/ folder: the source tree's, or the installed share/prior_slam/."""
    here = Path(__file__).resolve().parents[1] / 'config'
    if (here / 'bringup.yaml').is_file():
        return here
    for base in (Path(sys.prefix), Path(sys.prefix).parent):
        shared = base / 'share' / 'prior_slam' / 'config'
        if (shared / 'bringup.yaml').is_file():
            return shared
    return here


def ros_value(value: Any) -> str:
    """A parameter value as rcl's ``-p name:=value`` parses it (YAML flow style).

    rcl refuses a list of mixed numbers (``[1.025, 1.025, 0]``: "Sequence should be of same
    type"), so such a list is written as doubles; the nodes take whole numbers for doubles.
    """
    if (isinstance(value, list) and value
            and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)
            and any(isinstance(v, float) for v in value)):
        value = [float(v) for v in value]
    text = yaml.safe_dump(value, default_flow_style=True, width=10_000).strip()
    if text.endswith('...'):
        text = text[:-3].strip()
    return text


@dataclass
class ProcessSpec:
    """One process to supervise."""

    name: str
    module: str
    params_file: Path | None = None
    parameters: dict[str, Any] = field(default_factory=dict)
    remap: dict[str, str] = field(default_factory=dict)
    inputs: list[str] = field(default_factory=list)
    outputs: list[str] = field(default_factory=list)

    def command(self, python: str = sys.executable) -> list[str]:
        # prior_slam.nodes.entry holds a Ctrl-C that comes while the node starts (see there)
        code = (f'import sys; from prior_slam.nodes.entry import run; '
                f'sys.exit(run({self.name!r}, {self.module!r}))')
        cmd = [python, '-u', '-c', code, '--ros-args']
        if self.params_file is not None:
            cmd += ['--params-file', str(self.params_file)]
        for name, value in self.parameters.items():
            cmd += ['-p', f'{name}:={ros_value(value)}']
        for src, dst in self.remap.items():
            cmd += ['-r', f'{src}:={dst}']
        return cmd


@dataclass
class BringupChoices:
    """What the user asked for on the command line."""

    bag: str | None = None
    rate: float = 1.0
    start: float = 0.0
    plan: str | None = None
    prior: str | None = None
    uninformative: bool = False
    output_dir: str | None = None
    sets: Sequence[str] = ()
    no_depth: bool = False


def _expand(params: dict[str, Any], base: Path) -> dict[str, Any]:
    """Make ``$config/...`` values absolute paths under the bringup config's folder."""
    out = {}
    for k, v in params.items():
        if isinstance(v, str) and v.startswith('$config/'):
            v = str((base / v[len('$config/'):]).resolve())
        out[k] = v
    return out


def _mapping(value: Any, where: str) -> dict[str, Any]:
    if value is None:
        return {}
    if not isinstance(value, Mapping):
        msg = f'{where} must be a mapping, got {value!r}'
        raise ConfigError(msg)
    return dict(value)


def _targets(entries: Any, where: str) -> list[tuple[str, str, Any]]:
    """['node.param' or 'node.param=value', ...] -> [(node, param, value or ...)]."""
    out = []
    for entry in entries if isinstance(entries, list) else [entries]:
        text = str(entry)
        target, sep, raw = text.partition('=')
        node, dot, param = target.strip().partition('.')
        if not dot or not node or not param:
            msg = f"{where} entries must look like 'node.param' or 'node.param=value', got {text!r}"
            raise ConfigError(msg)
        out.append((node, param, (yaml.safe_load(raw) if raw.strip() else '') if sep else ...))
    return out


def parse_set(item: str) -> tuple[str, str, Any]:
    """``node.param=value`` (value in YAML: 1.5, true, [a, b], text) -> (node, param, value)."""
    target, sep, raw = item.partition('=')
    node, dot, param = target.strip().partition('.')
    if not sep or not dot or not node or not param:
        msg = f"--set must look like 'node.param=value', got {item!r}"
        raise ConfigError(msg)
    try:
        value = yaml.safe_load(raw) if raw.strip() else ''
    except yaml.YAMLError as err:
        msg = f'--set {item!r}: the value is not valid YAML ({err})'
        raise ConfigError(msg) from err
    return node, param, value


@functools.lru_cache(maxsize=None)
def node_parameters(module: str) -> tuple[str, ...] | None:
    """The parameters the node of ``module`` declares (its ``parameter_names()``, learnt
    without starting it) and those rclpy declares on every node; None when the module does
    not say (a node of the user's own), so nothing is checked."""
    from prior_slam.nodes.common import ROS_PARAMETERS

    try:
        names = getattr(importlib.import_module(module), 'parameter_names', None)
    except ImportError:
        return None
    return (*names(), *ROS_PARAMETERS) if callable(names) else None


def node_input_paths(module: str) -> dict[str, str]:
    """{parameter: 'file' | 'folder' | 'file or folder'} of the parameters naming what the
    node of ``module`` reads as it starts (prior_slam.nodes.INPUT_PATHS); {} for a node of
    another package."""
    from prior_slam.nodes import INPUT_PATHS

    package, _, name = module.rpartition('.')
    return dict(INPUT_PATHS.get(name, {})) if package == 'prior_slam.nodes' else {}


def _params_file_values(path: Path, node: str) -> dict[str, Any]:
    """The ros__parameters a parameter file gives ``node`` (under its name, /name, /**/name
    or /**; later sections win, as rcl applies them); {} when the file does not parse (the
    node reports that itself)."""
    try:
        data = yaml.safe_load(path.read_text(encoding='utf-8'))
    except (OSError, UnicodeDecodeError, yaml.YAMLError):
        return {}
    out: dict[str, Any] = {}
    if not isinstance(data, Mapping):
        return out
    for key, section in data.items():
        if str(key) in (node, f'/{node}', f'/**/{node}', '/**', '**') \
                and isinstance(section, Mapping) \
                and isinstance(section.get('ros__parameters'), Mapping):
            out.update(section['ros__parameters'])
    return out


def check_input_paths(spec: ProcessSpec) -> None:
    """ConfigError (one line, naming the parameter and the path) when a parameter that names
    what ``spec``'s node reads as it starts (a plan, a prior, a bag, a saved run) gives a path
    that is not there: the node would fail only once every node is up.

    A value comes from the node's parameters, else from its parameter file; a relative path is
    the nodes' (bringup's) working directory's, and an empty one means unset."""
    kinds = node_input_paths(spec.module)
    if not kinds:
        return
    values = {**(_params_file_values(spec.params_file, spec.name)
                 if spec.params_file is not None else {}), **spec.parameters}
    for param, kind in kinds.items():
        value = values.get(param)
        if not isinstance(value, str) or not value:
            continue
        path = Path(os.path.expanduser(value))
        where = '' if path.is_absolute() else f' (relative to {os.getcwd()!r})'
        if not path.exists():
            why = 'does not exist'
        elif kind == 'file' and not path.is_file():
            why = 'is not a file'
        elif kind == 'folder' and not path.is_dir():
            why = 'is not a folder'
        else:
            continue
        msg = f'{spec.name}.{param} {value!r} {why}{where}'
        raise ConfigError(msg)


def _close_names(name: str, choices: Sequence[str]) -> str:
    close = difflib.get_close_matches(name, list(choices), n=3, cutoff=0.6)
    return f'; did you mean {" or ".join(repr(c) for c in close)}?' if close else ''


def check_parameter(spec: ProcessSpec, param: str, why: str) -> None:
    """ConfigError (one line) when ``spec``'s node declares no parameter ``param``: rclpy
    would take it without a word and the node would run on its default."""
    names = node_parameters(spec.module)
    if names is None or param in names:
        return
    hint = _close_names(param, names) or f'; its parameters: {", ".join(sorted(names))}'
    msg = f'{why}: {spec.name} has no parameter {param!r}{hint}'
    raise ConfigError(msg)


def load_bringup_yaml(path: str | os.PathLike[str]) -> dict[str, Any]:
    p = Path(path)
    if not p.is_file():
        msg = f'bringup config {str(p)!r} does not exist'
        raise ConfigError(msg)
    try:
        data = yaml.safe_load(p.read_text(encoding='utf-8'))
    except yaml.YAMLError as err:
        msg = f'bringup config {str(p)!r} is not valid YAML: {err}'
        raise ConfigError(msg) from err
    root = _mapping(data, f'bringup config {str(p)!r}').get('bringup')
    return _mapping(root, f"'bringup' in {str(p)!r}")


def plan_bringup(config_path: str | os.PathLike[str], choices: BringupChoices,
                 bag_topics: Sequence[str] | None = None,
                 mounting: Callable[[Sequence[str]], tuple[Any, ...] | None] | None = None
                 ) -> tuple[list[ProcessSpec], dict]:
    """The processes to start (nodes first, the player last) and the supervisor settings.

    ``bag_topics`` (the bag's topics) lets the player skip topics a started node publishes
    itself (a bag's /scan when depth_to_scan_node makes one) and wait for the nodes' inputs.
    ``mounting(topics)`` gives (frame, [x, y, yaw] in the base frame[, upside down]) of the
    first of these bag topics whose frame the bag's transforms place: fastslam_node's
    ``sensor_pose`` (and ``sensor_upside_down``) then come from the bag (tf2 is not installed
    to look it up live; ``--set`` still wins).
    """
    cfg_path = Path(config_path)
    cfg = load_bringup_yaml(cfg_path)
    base = cfg_path.parent
    nodes_cfg = _mapping(cfg.get('nodes'), "'bringup.nodes'")
    specs: dict[str, ProcessSpec] = {}
    for name, raw in nodes_cfg.items():
        entry = _mapping(raw, f"'bringup.nodes.{name}'")
        if not entry.get('enabled', True):
            continue
        params_file = entry.get('params_file')
        pf = None
        if params_file:
            pf = Path(params_file) if Path(params_file).is_absolute() else base / params_file
            if not pf.is_file():
                msg = f"parameter file {str(pf)!r} of node {name!r} does not exist"
                raise ConfigError(msg)
        specs[name] = ProcessSpec(
            name=name, module=str(entry.get('module', f'prior_slam.nodes.{name}')),
            params_file=pf,
            parameters=_expand(_mapping(entry.get('parameters'), f'{name}.parameters'), base),
            remap={str(k): str(v) for k, v in _mapping(entry.get('remap'),
                                                        f'{name}.remap').items()},
            inputs=[str(t) for t in entry.get('inputs') or []],
            outputs=[str(t) for t in entry.get('outputs') or []])
    depth_nodes = [str(n) for n in cfg.get('depth_nodes') or ['depth_to_scan_node']]
    notes: list[str] = []
    no_depth = choices.no_depth
    if not no_depth and choices.bag and bag_topics is not None:
        # a laser robot's bag: scans and no depth images. Started, the depth node would wait
        # for ever and its /scan would shadow the bag's, so nothing would be mapped.
        have = set(bag_topics)
        depth = [specs[n] for n in depth_nodes if n in specs]
        if depth and not any(t in have or f'{t}/compressedDepth' in have
                             for s in depth for t in s.inputs[:1]) \
                and any(t in have for s in depth for t in s.outputs):
            no_depth = True
            made = sorted({t for s in depth for t in s.outputs} & have)
            notes.append(f'bag {choices.bag!r} has {", ".join(made)} and no depth images: '
                         f'started without {", ".join(s.name for s in depth)} (as --no-depth), '
                         f'mapping the bag\'s own scans')
    if no_depth:
        for name in depth_nodes:
            specs.pop(str(name), None)
        # what describes the depth camera goes with it (the Kinect's mount is not a laser's)
        for item in cfg.get('depth_parameters') or []:
            node, _, param = str(item).partition('.')
            if node in specs:
                specs[node].parameters.pop(param, None)
    if not specs:
        raise ConfigError(f'bringup config {str(cfg_path)!r} enables no node')

    def put(node: str, param: str, value: Any, why: str) -> None:
        if node not in specs:
            have = ', '.join(specs)
            msg = (f'{why}: node {node!r} is not started (nodes: {have})'
                   f'{_close_names(node, list(specs))}')
            raise ConfigError(msg)
        specs[node].parameters[param] = value

    options = _mapping(cfg.get('options'), "'bringup.options'")
    given = [k for k, v in (('plan', choices.plan), ('prior', choices.prior),
                            ('uninformative', choices.uninformative)) if v]
    if len(given) > 1:
        msg = f'choose one of --plan, --prior, --uninformative, got {given}'
        raise ConfigError(msg)
    for key, value in (('plan', choices.plan), ('prior', choices.prior),
                       ('uninformative', choices.uninformative),
                       ('output_dir', choices.output_dir)):
        if not value:
            continue
        if key not in options:
            msg = f"bringup config has no 'options.{key}' telling which parameter --{key} sets"
            raise ConfigError(msg)
        if key in ('plan', 'prior') and not Path(str(value)).is_file():
            msg = f'--{key} {value!r} does not exist'
            raise ConfigError(msg)
        for node, param, fixed in _targets(options[key], f"'options.{key}'"):
            v = fixed if fixed is not ... else (
                str(Path(str(value)).resolve()) if key != 'uninformative' else True)
            put(node, param, v, f'--{key.replace("_", "-")}')

    settings = _mapping(cfg.get('supervisor'), "'bringup.supervisor'")
    player: ProcessSpec | None = None
    if choices.bag:
        if not Path(choices.bag).exists():
            msg = f'bag {choices.bag!r} does not exist'
            raise ConfigError(msg)
        with_bag = _mapping(cfg.get('with_bag'), "'bringup.with_bag'")
        for spec in specs.values():
            spec.parameters = {**_mapping(with_bag.get('parameters'), 'with_bag.parameters'),
                               **spec.parameters}
        pcfg = _mapping(cfg.get('player'), "'bringup.player'")
        pf = pcfg.get('params_file')
        player = ProcessSpec(
            name=PLAYER, module=str(pcfg.get('module', f'prior_slam.nodes.{PLAYER}')),
            params_file=(base / pf) if pf else None,
            parameters={**_expand(_mapping(pcfg.get('parameters'), 'player.parameters'), base),
                        'bag': str(Path(choices.bag).resolve()), 'rate': float(choices.rate),
                        'start_offset': float(choices.start), 'exit_on_end': True})
        if bag_topics is not None:
            produced = {t for s in specs.values() for t in s.outputs}
            keep = [t for t in bag_topics if t not in produced]
            if len(keep) < len(bag_topics):
                player.parameters['topics'] = keep
            wanted = sorted({t for s in specs.values() for t in s.inputs} & set(keep))
            if wanted:
                player.parameters['wait_for_subscribers'] = wanted
        if mounting is not None and SLAM_NODE in specs:
            # the frame fastslam_node's scans come from: a depth node's image (its scans are
            # that camera's), else the bag's own scans
            depth_specs = [s for n, s in specs.items() if n in depth_nodes and s.inputs]
            depth_inputs = [s.inputs[0] for s in depth_specs]
            found = None
            for spec in depth_specs:
                camera = mounting([spec.inputs[0]])
                if camera is None:
                    continue
                if len(camera) > 2 and camera[2]:
                    # an upside-down camera's strip row (camera_height) counts from the other
                    # side of cy
                    spec.parameters['upside_down'] = True
                found = camera if found is None else found
            if found is None:
                found = mounting([t for t in specs[SLAM_NODE].inputs if t not in depth_inputs])
            if found is not None:
                specs[SLAM_NODE].parameters['sensor_pose'] = [float(v) for v in found[1]]
                if len(found) > 2 and found[2]:
                    specs[SLAM_NODE].parameters['sensor_upside_down'] = True
    for item in choices.sets:
        node, param, value = parse_set(item)
        if player is not None and node in (PLAYER, 'player'):
            check_parameter(player, param, f'--set {item!r}')
            player.parameters[param] = value
            continue
        if node in specs:
            check_parameter(specs[node], param, f'--set {item!r}')
        put(node, param, value, f'--set {item!r}')
    if player is not None and bag_topics is not None:
        # the topics the player sends: the bag's, and those its remap renames them to
        remapped = [str(r).split(':=', 1)[1] for r in player.parameters.get('remap') or []
                    if ':=' in str(r)]
        settings = {**settings, 'warnings': notes + _missing_inputs(
            specs, list(bag_topics) + remapped, choices.bag)}
    out = list(specs.values()) + ([player] if player is not None else [])
    for spec in out:
        check_input_paths(spec)
    return out, settings


class Supervisor:
    """Runs processes, prefixes their output, stops them all when one ends or on a signal."""

    OK_STOP_CODES = (0, -signal.SIGINT, 128 + signal.SIGINT, -signal.SIGTERM)

    def __init__(self, specs: Sequence[ProcessSpec], env: Mapping[str, str] | None = None,
                 out: IO[str] | None = None, stop_timeout: float = 30.0,
                 linger: float = 1.0, python: str = sys.executable,
                 large_data: bool = True, pending: Sequence[int] | None = None) -> None:
        self.specs = list(specs)
        # SIGINT / SIGTERM caught before run() took the signals over (`prior-slam bringup`
        # catches them from its first moment): run() acts on them as on its own
        self._pending = pending if pending is not None else []
        self.env = dict(os.environ if env is None else env)
        ensure_localhost_discovery(self.env)
        if large_data:
            from prior_slam.player import ensure_large_data_transport

            ensure_large_data_transport(self.env)
        self.env.setdefault('PYTHONUNBUFFERED', '1')
        self.env.setdefault('RCUTILS_COLORIZED_OUTPUT', '0')
        self.out = out if out is not None else sys.stdout
        self.stop_timeout = float(stop_timeout)
        self.linger = float(linger)
        self.python = python
        self.procs: dict[str, subprocess.Popen[str]] = {}
        self.codes: dict[str, int] = {}
        self.reason = ''
        self._lock = threading.Lock()
        self._readers: list[threading.Thread] = []
        self._signal: int | None = None
        self._signals = 0             # SIGINT / SIGTERM received: one more while stopping hurries
        self._stopping_at = 0         # how many had come when stop_all began
        self._width = max((len(s.name) for s in self.specs), default=0)

    # -- output --------------------------------------------------------------------------------

    def say(self, text: str) -> None:
        self._emit('bringup', text)

    def _emit(self, name: str, line: str) -> None:
        with self._lock:
            self.out.write(f'[{name}]'.ljust(self._width + 3) + line.rstrip('\n') + '\n')
            self.out.flush()

    def _pump(self, name: str, stream: IO[str]) -> None:
        for line in iter(stream.readline, ''):
            self._emit(name, line)
        stream.close()

    # -- processes -----------------------------------------------------------------------------

    def start(self) -> None:
        for spec in self.specs:
            if self._signal is not None:
                break   # told to stop: start no more
            proc = subprocess.Popen(  # noqa: S603 (our own interpreter and module)
                spec.command(self.python), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                stdin=subprocess.DEVNULL, text=True, env=self.env, start_new_session=True,
                preexec_fn=_die_with_parent, bufsize=1)
            self.procs[spec.name] = proc
            t = threading.Thread(target=self._pump, args=(spec.name, proc.stdout),
                                 name=f'out-{spec.name}', daemon=True)
            t.start()
            self._readers.append(t)
            self.say(f'started {spec.name} (pid {proc.pid})')

    def _on_signal(self, signum: int, _frame: Any) -> None:
        self._signal = signum
        self._signals += 1

    def run(self, should_stop: Callable[[], bool] | None = None) -> int:
        """Start everything, supervise, stop; 0 when every process ended cleanly.

        Ends when the player finishes (its bag ended), when a node exits on its own (failure),
        on SIGINT / SIGTERM, or when ``should_stop()`` says so.
        """
        handlers = {}
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                handlers[sig] = signal.signal(sig, self._on_signal)
        for sig in list(self._pending):
            self._on_signal(sig, None)
        failed = False
        try:
            self.start()
            failed = self._watch(should_stop)
        finally:
            self.stop_all()
            for sig, old in handlers.items():
                signal.signal(sig, old)
        bad = {n: c for n, c in self.codes.items() if c not in self.OK_STOP_CODES}
        if bad and not failed:
            self.say('not every process stopped cleanly: '
                     + ', '.join(f'{n} exit code {c}' for n, c in bad.items()))
        return 1 if failed or bad else 0

    def _watch(self, should_stop: Callable[[], bool] | None) -> bool:
        while True:
            if self._signal is not None:
                self.reason = f'received {signal.Signals(self._signal).name}'
                self.say(f'{self.reason}; stopping every node' if self.procs
                         else f'{self.reason} before any node started')
                return False
            if should_stop is not None and should_stop():
                self.reason = 'asked to stop'
                return False
            for name, proc in self.procs.items():
                code = proc.poll()
                if code is None:
                    continue
                self.codes[name] = code
                if name == PLAYER and code == 0:
                    self.reason = 'the bag ended'
                    self.say(f'{self.reason}; letting the nodes finish for {self.linger:g} s')
                    self._linger()
                    return False
                self.reason = f'{name} exited with code {code}'
                self.say(f'{self.reason}; stopping the others')
                return True
            time.sleep(0.05)  # supervisor poll period, not a synchronisation

    def _linger(self) -> None:
        """Let the nodes process what is queued (bounded); a node dying meanwhile still counts."""
        end = time.monotonic() + self.linger
        while time.monotonic() < end and self._signal is None:
            time.sleep(0.05)

    def stop_all(self) -> None:
        """Stop the processes still running one after another: the player first, then the
        nodes in the reverse order of their start, each given ``stop_timeout`` seconds after
        its SIGINT, then SIGTERM, then SIGKILL. A signal received meanwhile (a second Ctrl-C)
        hurries it: SIGTERM to the node waited for and each one after it (our nodes save on
        SIGTERM too), SIGKILL 3 s later.

        One at a time because a node tears its DDS participant down as it exits, and there
        rmw_fastrtps first clears the participant's listener, which Fast DDS 2.14 does by
        waiting for any discovery callback then running: that wait's infinite timeout
        overflows into an invalid time, so it spins holding the mutex the callback needs to
        finish, for ever, deaf to SIGINT and SIGTERM. Callbacks run when peers leave; with
        every node stopped at once, a node's teardown met one now and then (a node that never
        stopped, about 1 in 150 stops here, more under load). A node stopped while the others
        are still up, or already gone, sees no peer leave as it tears down.
        """
        if not self.procs:
            return
        alive = {n: p for n, p in self.procs.items() if p.poll() is None}
        order = sorted(alive, key=lambda n: (n != PLAYER, -list(self.procs).index(n)))
        self._stopping_at = self._signals
        for name in order:
            self._stop_one(name, alive[name])
        for name, proc in self.procs.items():
            if proc.returncode is None:
                proc.wait()
            self.codes.setdefault(name, proc.returncode)
            if name in alive:
                self.codes[name] = proc.returncode
        for t in self._readers:
            t.join(2.0)
        summary = ', '.join(f'{n} {c}' for n, c in self.codes.items())
        self.say(f'all stopped (exit codes: {summary})')

    def _hurried(self) -> bool:
        """A SIGINT / SIGTERM came while stopping (a second Ctrl-C): no more waiting out
        each node's stop_timeout, one after another."""
        return self._signals > self._stopping_at

    def _stop_one(self, name: str, proc: subprocess.Popen[str]) -> None:
        if not self._hurried():
            _send(proc, signal.SIGINT)
            end = time.monotonic() + self.stop_timeout
            while proc.poll() is None and time.monotonic() < end and not self._hurried():
                time.sleep(0.05)  # supervisor poll period, not a synchronisation
            if proc.poll() is not None:
                return
            if self._hurried():
                self.say(f'signal received while stopping; terminating {name}')
            else:
                self.say(f'{name} did not stop within {self.stop_timeout:g} s; terminating')
        _send(proc, signal.SIGTERM)
        try:
            proc.wait(3.0)
        except subprocess.TimeoutExpired:
            self.say(f'{name} ignored SIGTERM; killing')
            _send(proc, signal.SIGKILL)
            proc.wait()


def _send(proc: subprocess.Popen[str], sig: int) -> None:
    try:
        proc.send_signal(sig)
    except ProcessLookupError:
        pass


def _die_with_parent() -> None:
    """In the child: receive SIGTERM if bringup itself dies (Linux), so no node is orphaned;
    and start with SIGINT blocked, until the node records it (:mod:`prior_slam.nodes.entry`):
    a stop forwarded while it imports waits instead of raising in the middle of an import
    (block_sigint is imported before the fork: no import runs in the child)."""
    block_sigint()
    try:
        import ctypes

        libc = ctypes.CDLL('libc.so.6', use_errno=True)
        libc.prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def bag_topics(bag: str) -> list[str]:
    from prior_slam.io.bag import BagReader

    with BagReader(bag) as reader:
        return sorted(reader.topics)


def _missing_inputs(specs: dict[str, ProcessSpec], bag_topics: Sequence[str], bag: str
                    ) -> list[str]:
    """A warning for each input of a started node that the bag lacks and no other started node
    makes (that node would wait for ever; a depth image's compressedDepth variant counts;
    camera info is the depth node's own concern)."""
    have = set(bag_topics)
    produced = {t for s in specs.values() for t in s.outputs}
    out = []
    for spec in specs.values():
        for topic in spec.inputs:
            if topic in produced or topic in have or f'{topic}/compressedDepth' in have:
                continue
            if topic.endswith('camera_info'):
                continue
            makers = [s.name for s in specs.values() if topic in s.outputs]
            out.append(f'bag {bag!r} has no {topic!r}, which {spec.name} needs (it will wait '
                       f'for it)' + (f'; {", ".join(makers)} would make it' if makers else '')
                       + f'; the bag\'s topics: {", ".join(sorted(have)) or "none"}'
                       + (_odometry_hint(have, spec.name) if topic.endswith('odom') else ''))
    return out


def _odometry_hint(have: set[str], node: str) -> str:
    """How to give a node the odometry of a bag without its odometry topic: another topic
    named like one (remapped to), or, for odometry sent only on /tf, `prior-slam slam`."""
    others = sorted(t for t in have if 'odom' in t.rsplit('/', 1)[-1])
    if others:
        return (f'; if {", ".join(repr(t) for t in others)} is the odometry, remap to it in '
                f'{node}\'s remap: of the bringup config')
    if any(t == '/tf' or t.endswith('/tf') for t in have):
        return (f'; if the odometry is only on /tf (odom -> base transforms), {node} cannot '
                f'read it: map the bag offline with `prior-slam slam BAG` (it reads /tf '
                f'odometry)')
    return ''


def bag_mounting(bag: str, topics: Sequence[str]
                 ) -> tuple[str, tuple[float, float, float], bool] | None:
    """(frame, planar pose in the base frame, whether it is upside down) of the first of
    ``topics`` in ``bag`` whose first message's frame the bag's transforms place; None if
    none. The base frame is the child frame of the bag's odometry (the first Odometry topic of
    ``topics``, else /odom) when it names one, else base_link or base_footprint."""
    from prior_slam.io.bag import BagReader
    from prior_slam.offline import (ODOM_TOPIC, ODOM_TYPES, first_frame, mount_chain,
                                    odometry_child_frame, static_transforms)

    with BagReader(bag) as reader:
        have = reader.topics
        odom = [t for t in (*topics, ODOM_TOPIC) if have.get(t) == ODOM_TYPES[0]]
        base = odometry_child_frame(reader, odom[0]) if odom else None
        frames = [(t, first_frame(reader, t)) for t in topics if t in have]
        static = static_transforms(reader, tuple(f for _, f in frames), base)
        if not static:
            return None
        for _, frame in frames:
            found = mount_chain(static, frame, base) if frame else None
            if found is not None:
                return frame, found[1], found[2]
    return None


def run_bringup(choices: BringupChoices, config_path: str | os.PathLike[str] | None = None,
                out: IO[str] | None = None, print_only: bool = False,
                should_stop: Callable[[], bool] | None = None,
                env: Mapping[str, str] | None = None,
                early_signals: Sequence[int] | None = None) -> int:
    """Plan and run a bringup; returns the exit code (0 clean, 1 a node failed).

    ``early_signals`` gets the SIGINT / SIGTERM caught by the caller from before the call
    (while planning too); the supervisor acts on them as on its own.
    """
    path = Path(config_path) if config_path else config_dir() / 'bringup.yaml'
    topics = bag_topics(choices.bag) if choices.bag else None
    specs, settings = plan_bringup(path, choices, topics,
                                   mounting=(lambda t: bag_mounting(choices.bag, t))
                                   if choices.bag else None)
    stream = out if out is not None else sys.stdout
    for warning in settings.get('warnings', []):
        stream.write(f'[bringup]            warning: {warning}\n')
    if print_only:
        import shlex

        for spec in specs:
            stream.write(f'{spec.name}: {shlex.join(spec.command())}\n')
        return 0
    sup = Supervisor(specs, env=env, out=stream,
                     stop_timeout=float(settings.get('stop_timeout', 30.0)),
                     linger=float(settings.get('linger', 1.0)),
                     large_data=bool(settings.get('dds_large_data', True)),
                     pending=early_signals)
    return sup.run(should_stop)
