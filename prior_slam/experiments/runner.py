"""Run many experiment configurations in parallel, cache their results, survive failures.

A :class:`Job` names a function (``'package.module:function'``) and a JSON-able configuration.
The function is called as ``function(config, workdir)`` in a worker process and returns a
JSON-able dict. Results are cached under ``cache_dir/<key>.json``, where the key is a hash of
the function name, the configuration and the function's module ``VERSION`` (bump it when the
code's results change), so a re-run only does what changed. A cached result may list output
files under ``'outputs'``; the entry counts only while they all exist.

The pool starts one process per job, at most ``jobs`` at a time. A job that raises, or whose
process dies (a crash, the OOM killer), is reported with its reason; the other jobs finish. A
process per job (forked, so it costs milliseconds) is what makes a hard crash attributable to
its own job: a shared pool loses every queued task when one worker dies.
"""
from __future__ import annotations

import hashlib
import importlib
import json
import multiprocessing as mp
import os
import sys
import time
import traceback
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from multiprocessing.connection import Connection, wait
from pathlib import Path
from typing import Any

from prior_slam.errors import ConfigError
from prior_slam.io.atomic import write_text_atomic


@dataclass(frozen=True)
class Job:
    """One configuration of one experiment function."""

    func: str                       # 'package.module:function'
    config: dict[str, Any]
    label: str = ''
    # Fixed when the job is made: source files edited while the pool runs must not change the
    # key a finished job is filed under.
    key: str = field(init=False, compare=False, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, 'key', config_key(self.func, self.config))


@dataclass
class JobResult:
    job: Job
    ok: bool
    result: dict[str, Any] | None = None
    error: str = ''
    wall_s: float = 0.0
    cached: bool = False
    details: str = ''

    def summary(self) -> str:
        name = self.job.label or self.job.key[:12]
        if self.ok:
            how = 'cached' if self.cached else f'{self.wall_s:.1f} s'
            return f'ok      {name} ({how})'
        return f'FAILED  {name}: {self.error}'


@dataclass
class RunReport:
    results: list[JobResult] = field(default_factory=list)
    wall_s: float = 0.0

    @property
    def failed(self) -> list[JobResult]:
        return [r for r in self.results if not r.ok]

    @property
    def computed(self) -> list[JobResult]:
        return [r for r in self.results if r.ok and not r.cached]

    def by_label(self) -> dict[str, JobResult]:
        return {r.job.label: r for r in self.results}


def resolve(func: str) -> Callable[[dict[str, Any], Path], dict[str, Any]]:
    module_name, _, name = func.partition(':')
    if not name:
        msg = f"job function must be 'module:function', got {func!r}"
        raise ConfigError(msg)
    module = importlib.import_module(module_name)
    try:
        return getattr(module, name)
    except AttributeError as err:
        msg = f'job function {func!r}: module {module_name!r} has no {name!r}'
        raise ConfigError(msg) from err


PACKAGE = Path(__file__).resolve().parents[1]


def code_fingerprint(func: str) -> str:
    """Hash of the source files a job function's results depend on.

    The function's module may list them in ``CODE``: a dict from function name to glob
    patterns relative to the package (``'core/ism.py'``, ``'core/sim_*.py'``; or to the
    module's ``CODE_ROOT``). A cached result
    then stays valid only while those files are unchanged, so a fix in the mapping re-runs
    exactly the jobs it affects (a VERSION alone is easy to forget to bump).
    Without ``CODE`` the fingerprint is empty and the VERSION decides.
    """
    module_name, _, name = func.partition(':')
    try:
        module = importlib.import_module(module_name)
    except ImportError:
        return ''
    patterns = getattr(module, 'CODE', {}).get(name, ())
    root = Path(getattr(module, 'CODE_ROOT', PACKAGE))
    digest = hashlib.sha256()
    for pattern in patterns:
        for path in sorted(root.glob(pattern)):
            digest.update(str(path.relative_to(root)).encode('utf-8'))
            digest.update(path.read_bytes())
    return digest.hexdigest()[:16] if patterns else ''


def _version_of(func: str) -> str:
    module_name = func.partition(':')[0]
    try:
        module = importlib.import_module(module_name)
    except ImportError:
        return ''
    return str(getattr(module, 'VERSION', ''))


def plan_fingerprint(config: dict[str, Any]) -> str:
    """Hash of the floor plan a job reads (``config['plan']``: its YAML and its image), so an
    edited drawing re-runs what it feeds, as edited code does; '' without one."""
    plan = config.get('plan')
    if not isinstance(plan, str) or not plan:
        return ''
    path = Path(plan)
    if not path.is_file():
        return ''
    digest = hashlib.sha256(path.read_bytes())
    try:
        import yaml

        doc = yaml.safe_load(path.read_text(encoding='utf-8'))
        image = Path(str(doc.get('image', ''))) if isinstance(doc, dict) else None
    except (OSError, UnicodeDecodeError, yaml.YAMLError):
        image = None
    if image is not None and str(image):
        image = image if image.is_absolute() else path.parent / image
        if image.is_file():
            digest.update(image.read_bytes())
    return digest.hexdigest()[:16]


def config_key(func: str, config: dict[str, Any]) -> str:
    """Stable hash of a job: the function, its module VERSION, the source of the code it runs
    (:func:`code_fingerprint`), the floor plan it reads (:func:`plan_fingerprint`) and the
    configuration."""
    try:
        text = json.dumps({'func': func, 'version': _version_of(func),
                           'code': code_fingerprint(func), 'plan': plan_fingerprint(config),
                           'config': config},
                          sort_keys=True, separators=(',', ':'), allow_nan=False)
    except (TypeError, ValueError) as err:
        msg = f'job configuration of {func!r} is not JSON-able: {err}'
        raise ConfigError(msg) from err
    return hashlib.sha256(text.encode('utf-8')).hexdigest()[:24]


class Cache:
    """Results on disk, one JSON file per job key."""

    def __init__(self, directory: str | os.PathLike[str]) -> None:
        self.dir = Path(directory)

    def path(self, key: str) -> Path:
        return self.dir / f'{key}.json'

    def get(self, job: Job) -> dict[str, Any] | None:
        p = self.path(job.key)
        if not p.is_file():
            return None
        try:
            entry = json.loads(p.read_text(encoding='utf-8'))
        except (OSError, ValueError):
            return None
        result = entry.get('result')
        if not isinstance(result, dict):
            return None
        if not all(Path(o).exists() for o in result.get('outputs', [])):
            return None
        return entry

    def put(self, job: Job, result: dict[str, Any], wall_s: float) -> None:
        entry = {'key': job.key, 'func': job.func, 'label': job.label, 'config': job.config,
                 'result': result, 'wall_s': wall_s, 'finished': time.time()}
        write_text_atomic(self.path(job.key), json.dumps(entry, allow_nan=True))


def workdir_for(root: str | os.PathLike[str], job: Job) -> Path:
    return Path(root) / job.key


def _child(func: str, config: dict[str, Any], workdir: str, conn: Connection) -> None:
    try:
        fn = resolve(func)
        Path(workdir).mkdir(parents=True, exist_ok=True)
        t0 = time.perf_counter()
        result = fn(dict(config), Path(workdir))
        if not isinstance(result, dict):
            msg = f'{func} returned {type(result).__name__}, not a dict'
            raise TypeError(msg)
        json.dumps(result, allow_nan=True)
        conn.send(('ok', result, time.perf_counter() - t0, ''))
    except BaseException as err:  # noqa: BLE001 (everything is reported to the parent)
        line = f'{type(err).__name__}: {err}'.splitlines()[0] if str(err) else type(err).__name__
        conn.send(('error', None, 0.0, line + '\n' + traceback.format_exc()))
    finally:
        conn.close()


def _context() -> mp.context.BaseContext:
    methods = mp.get_all_start_methods()
    return mp.get_context('fork' if 'fork' in methods else 'spawn')


def run_jobs(jobs: Sequence[Job], cache_dir: str | os.PathLike[str],
             work_root: str | os.PathLike[str] | None = None, n_jobs: int | None = None,
             rerun: bool = False, timeout_s: float | None = None,
             progress: Callable[[JobResult], None] | None = None) -> RunReport:
    """Run every job not in the cache (all with ``rerun``), at most ``n_jobs`` at a time."""
    n_jobs = max(1, int(n_jobs or os.cpu_count() or 1))
    cache = Cache(cache_dir)
    work_root = Path(work_root) if work_root is not None else Path(cache_dir).parent / 'work'
    t_start = time.perf_counter()
    report = RunReport()
    seen: dict[str, int] = {}
    todo: list[Job] = []
    for job in jobs:
        if job.key in seen:          # the same configuration twice: run it once
            continue
        seen[job.key] = len(seen)
        entry = None if rerun else cache.get(job)
        if entry is not None:
            r = JobResult(job, True, entry['result'], wall_s=float(entry.get('wall_s', 0.0)),
                          cached=True)
            report.results.append(r)
            if progress:
                progress(r)
        else:
            todo.append(job)
    ctx = _context()
    running: dict[Connection, tuple[Job, Any, float]] = {}
    queue = list(reversed(todo))

    def finish(job: Job, r: JobResult) -> None:
        report.results.append(r)
        if r.ok and r.result is not None:
            cache.put(job, r.result, r.wall_s)
        if progress:
            progress(r)

    while queue or running:
        while queue and len(running) < n_jobs:
            job = queue.pop()
            recv, send = ctx.Pipe(duplex=False)
            proc = ctx.Process(target=_child, args=(job.func, job.config,
                                                    str(workdir_for(work_root, job)), send),
                               daemon=True)
            proc.start()
            send.close()
            running[recv] = (job, proc, time.perf_counter())
        ready = wait(list(running), timeout=1.0)
        now = time.perf_counter()
        for conn in ready:
            job, proc, t0 = running.pop(conn)  # type: ignore[index]
            try:
                status, result, wall, details = conn.recv()
            except (EOFError, OSError):
                proc.join()
                status, result, wall = 'error', None, now - t0
                details = f'worker process died (exit code {proc.exitcode})'
            conn.close()
            proc.join()
            if status == 'ok':
                finish(job, JobResult(job, True, result, wall_s=wall))
            else:
                first = details.splitlines()[0] if details else 'failed'
                finish(job, JobResult(job, False, error=first, wall_s=now - t0,
                                      details=details))
        if timeout_s is not None:
            for conn, (job, proc, t0) in list(running.items()):
                if now - t0 > timeout_s:
                    proc.kill()
                    proc.join()
                    running.pop(conn)
                    conn.close()
                    finish(job, JobResult(job, False, error=f'timed out after {timeout_s:g} s',
                                          wall_s=now - t0))
    order = {k: i for k, i in seen.items()}
    report.results.sort(key=lambda r: order[r.job.key])
    report.wall_s = time.perf_counter() - t_start
    return report


def print_progress(r: JobResult) -> None:
    print(r.summary(), file=sys.stderr, flush=True)


def ok_results(report: RunReport, labels: Iterable[str]) -> dict[str, dict[str, Any]]:
    """The results of the given job labels, skipping failures (which the report lists)."""
    by = report.by_label()
    return {k: by[k].result for k in labels if k in by and by[k].ok}  # type: ignore[misc]
