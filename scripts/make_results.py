#!/usr/bin/env python3
"""Generate docs/RESULTS.md and its figures (docs/images/results_*.png) from the cached runs.

    .venv/bin/python scripts/make_results.py [--out out/experiments] [--real out/real_logs.txt]
        [--doc docs/RESULTS.md] [--jobs N]

The figures go in an images/ folder beside --doc, so a report of your own building's runs
(`prior-slam experiments ... --buildings my_floor.yaml --out OUT`, then `--out OUT --doc
OUT/REPORT.md`) leaves the repository's page alone.

Reads OUT/<experiment>/results.json (written by `prior-slam experiments`) and, when present,
the printed output of benchmarks/real_logs.py (out/real_logs.txt). Nothing is run here:
the numbers are the runs' numbers.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from prior_slam.io.atomic import atomic_path, write_text_atomic  # noqa: E402

IMAGES = REPO / 'docs' / 'images'
REAL_COMMAND = ('.venv/bin/python benchmarks/real_logs.py --seeds 0,1,2 --csail-seeds '
                '0,1,2,3,4,5 --images docs/images | tee out/real_logs.txt')


JOBS = 2    # --jobs of the runs the page reports (make_results --jobs)


def set_jobs(n: int) -> None:
    global JOBS  # noqa: PLW0603
    JOBS = int(n)


EXPERIMENTS = ('informative', 'wrong_priors', 'optimise', 'localisation')
DEFAULT_OUT = REPO / 'out' / 'experiments'
DEFAULT_DOC = REPO / 'docs' / 'RESULTS.md'
DEFAULT_REAL = REPO / 'out' / 'real_logs.txt'


def invocation(doc: dict[str, Any] | None) -> dict[str, Any]:
    """The options an experiment's results.json was made with (empty for older results)."""
    inv = (doc or {}).get('invocation')
    return inv if isinstance(inv, dict) else {}


def _from(path: Path, cwd: Path) -> str:
    """``path`` as a command run in ``cwd`` names it: relative when inside ``cwd``."""
    p = Path(os.path.normpath(path if path.is_absolute() else cwd / path))
    try:
        return str(p.relative_to(cwd)) or '.'
    except ValueError:
        return str(p)


def _same(a: Path, b: Path) -> bool:
    return Path(os.path.normpath(a.resolve())) == Path(os.path.normpath(b.resolve()))


def commands(out: Path, doc_path: Path = DEFAULT_DOC,
             real_path: Path = DEFAULT_REAL) -> list[str]:
    """The commands that reproduce this report: each experiment as its results.json says it
    was run (buildings, seeds, --jobs, --out, --full, from the folder it was run in), then
    this script with the --out / --doc / --real it was given."""
    out = out.resolve()
    runs: list[tuple[Path, str, str]] = []        # (cwd, experiment, its options)
    old = False
    for name in EXPERIMENTS:
        doc = load(out, name)
        if doc is None:
            continue
        inv = invocation(doc)
        old |= not inv
        cwd = Path(inv.get('cwd') or REPO)
        blds = sorted({r['building'] for r in doc.get('rows', [])}) or sorted(
            {s.split()[0] for m in doc.get('models', {}).values() for s in m['scenarios']})
        blds = inv.get('buildings') or doc.get('buildings_given') or blds
        seeds = ' '.join(str(x) for x in inv.get('seeds', doc['seeds']))
        opts = f"--seeds {seeds} --jobs {inv.get('jobs', JOBS)}"
        given = Path(inv['out']) if inv.get('out') else out
        if not _same(cwd / given, cwd / 'out' / 'experiments'):
            opts += f' --out {given if inv.get("out") else _from(out, cwd)}'
        if inv.get('full'):
            opts += ' --full'
        if blds:
            opts += f' --buildings {" ".join(blds)}'
        runs.append((cwd, name, opts))
    base = runs[0][0] if runs else REPO
    prior = _from(REPO / '.venv' / 'bin' / 'prior-slam', base)
    lines = [] if _same(base, REPO) else [f'cd {base}']
    if len(runs) == len(EXPERIMENTS) and len({(c, o) for c, _n, o in runs}) == 1:
        runs = [(base, 'all', runs[0][2])]      # one `experiments all`
    for cwd, name, opts in runs:
        line = f'{prior} experiments {name} {opts}'
        if not _same(cwd, base):
            line = f'(cd {cwd} && {_from(REPO / ".venv" / "bin" / "prior-slam", cwd)} ' \
                   f'experiments {name} {opts})'
        lines.append(line)
    lines.append(REAL_COMMAND if _same(base, REPO) else f'(cd {REPO} && {REAL_COMMAND})')
    me = (f"{_from(REPO / '.venv' / 'bin' / 'python', base)} "
          f"{_from(REPO / 'scripts' / 'make_results.py', base)}")
    if not _same(out, DEFAULT_OUT):
        me += f' --out {_from(out, base)}'
    if not _same(Path(doc_path), DEFAULT_DOC):
        me += f' --doc {_from(Path(doc_path).resolve(), base)}'
    if not _same(Path(real_path), DEFAULT_REAL):
        me += f' --real {_from(Path(real_path).resolve(), base)}'
    if old and JOBS != 2:
        me += f' --jobs {JOBS}'
    return lines + [me]


def _shown(path: Path) -> str:
    """``path`` relative to the repository when it is inside it."""
    try:
        return str(path.resolve().relative_to(REPO))
    except ValueError:
        return str(path)


def machine() -> str:
    model = 'unknown CPU'
    try:
        out = subprocess.run(['lscpu'], capture_output=True, text=True, check=False).stdout
        for line in out.splitlines():
            if line.lower().startswith('model name'):
                model = line.split(':', 1)[1].strip()
    except OSError:
        pass
    load = ''
    try:
        load = ', load average at generation {:.1f} / {:.1f} / {:.1f} (1 / 5 / 15 min)'.format(
            *os.getloadavg())
    except OSError:
        pass
    return f'{model}, {os.cpu_count()} cores, Python {platform.python_version()}{load}'


DESCRIPTIONS = {
    'arena': 'the bundled arena (3 x 4 m, three rooms; a full tour with a circle in each room)',
    'office': 'the bundled office (12 x 8 m, corridor and seven rooms; a quick pass through '
              'every room)',
    'wrs_arena': 'the WRS 2020 arena blueprint (its image width taken as the dimensioned 6 m, '
                 'so about 10% too large, which the simulated building shares; built from the '
                 'extracted walls, which keep the furniture blocks and some dimension arrows)',
}


def users(name: str) -> bool:
    """Whether a building is a user's own plan (not bundled, not a dataset floor)."""
    return name not in DESCRIPTIONS and not name.startswith('mlstruct_')


def plan_given(out: Path, name: str) -> str | None:
    """The plan YAML a user's building ``name`` was given as (--buildings), if recorded."""
    for exp in EXPERIMENTS:
        doc = load(out, exp)
        for b in invocation(doc).get('buildings') or (doc or {}).get('buildings_given') or []:
            path = Path(b)
            if path.suffix.lower() in ('.yaml', '.yml') and name in (
                    path.stem, f'{path.parent.name}_{path.stem}'):
                return b
    return None


def buildings_text(out: Path) -> str:
    names: set[str] = set()
    for exp in EXPERIMENTS:
        doc = load(out, exp) or {}
        names |= {r['building'] for r in doc.get('rows', [])}
        names |= {x.split()[0] for m in doc.get('models', {}).values()
                  for x in m.get('scenarios', [])}
    parts = []
    for n in sorted(names):
        if n in DESCRIPTIONS:
            parts.append(DESCRIPTIONS[n])
        elif n.startswith('mlstruct_'):
            parts.append(f'MLSTRUCT-FP floor {n.split("_", 1)[1]} (plan YAML written to '
                         'out/experiments/plans: resolution 1/scale, origin [0, -height/scale, '
                         '0]; built from the extracted walls; a 90 s partial tour, scored on '
                         'the region it explored)')
        else:
            given = plan_given(out, n)
            parts.append(f'{n} (your floor plan{f" {given}" if given else ""}, simulated from '
                         'its drawing)')
    return 'Buildings: ' + '; '.join(parts) + '.' if parts else 'Buildings: none run yet.'


def tours_text(out: Path) -> str:
    """The `prior-slam simulate` tour options each building had, as the runs recorded."""
    tours: dict[str, list[str]] = {}
    for exp in EXPERIMENTS:
        tours.update(invocation(load(out, exp)).get('tours') or {})
    head = ('Each is simulated with `prior-slam simulate --tour --readings-per-pose {1,3} '
            '--seed S`')
    if not tours:
        return (head + ' (the options per building are TOUR_ARGS in '
                'prior_slam/experiments/common.py)')
    from prior_slam.experiments.common import PARTIAL_TOUR

    def of(b: str, a: list[str]) -> str:
        shown = f"`{' '.join(a)}`" if a else 'the whole tour (no more options)'
        if users(b):
            shown += (' (the partial tour of a plan without `tour:`)'
                      if a in (PARTIAL_TOUR, PARTIAL_TOUR[:-2]) else " (its plan's `tour:`)")
        return f'{b}: {shown}'

    text = head + ' and these tour options: ' + '; '.join(of(b, a)
                                                          for b, a in sorted(tours.items()))
    if any(users(b) for b in tours):
        text += ('. A plan of your own without a `tour:` key gets the partial tour of a large '
                 'floor (`--duration 90`, stops 1.5 m apart); its YAML\'s `tour: [...]` '
                 '(`prior-slam simulate` options) gives its own')
    return text


def run_times(out: Path) -> dict[str, tuple[int, float]]:
    """Per job kind (module name, 'simulate' for the bags): the number of runs and the sum of
    their wall times, from the cache (the latest entry of each run label, of the buildings and
    seeds the results show)."""
    blds: set[str] = set()
    seeds: set[str] = set()
    labels: dict[str, set[str]] = {}     # experiment -> the labels of its jobs, when it says
    for name in ('informative', 'wrong_priors', 'localisation', 'optimise'):
        doc = load(out, name) or {}
        seeds |= {str(x) for x in doc.get('seeds', [])}
        blds |= {r['building'] for r in doc.get('rows', [])}
        if 'labels' in doc:
            labels[name] = set(doc['labels'])
    latest: dict[str, dict[str, Any]] = {}
    for f in (out / 'cache').glob('*.json'):
        try:
            e = json.loads(f.read_text(encoding='utf-8'))
        except (OSError, ValueError):
            continue
        if e.get('finished', 0) >= latest.get(e.get('label', ''), {}).get('finished', -1):
            latest[e.get('label', '')] = e
    sums: dict[str, tuple[int, float]] = {}
    for label, e in latest.items():
        words = label.split()
        if len(words) < 3 or not blds & set(words[1:3]) or words[-1] not in seeds:
            continue
        kind = e['func'].split(':')[1] if e['func'].endswith(':simulate') else \
            e['func'].split(':')[0].rsplit('.', 1)[-1]
        if kind in labels and label not in labels[kind]:
            continue            # a run of an earlier form of the experiment
        n, t = sums.get(kind, (0, 0.0))
        sums[kind] = (n + 1, t + float(e.get('wall_s', 0.0)))
    return sums


def wall_times(out: Path) -> str:
    times = run_times(out)
    rows = ['| experiment | seeds | wall time of the last invocation (s) | runs | sum of the '
            'runs\' wall times (s) | runs failed |', '|---|---|---|---|---|---|']
    for name in ('simulate', 'informative', 'wrong_priors', 'localisation', 'optimise'):
        doc = load(out, name) if name != 'simulate' else None
        n, t = times.get(name, (0, 0.0))
        if doc is not None:
            rows.append(f"| {name} | {doc['seeds']} | {doc['wall_s']:.0f} | {n} | {t:.0f} | "
                        f"{len(doc.get('failed') or [])} |")
        elif name == 'simulate' and n:
            rows.append(f'| simulate (the bags, `prior-slam simulate`) | | | {n} | {t:.0f} | |')
    jobs = {invocation(load(out, n)).get('jobs', JOBS) for n in EXPERIMENTS
            if load(out, n) is not None} or {JOBS}
    how = (f'`--jobs {jobs.pop()}`' if len(jobs) == 1 else
           '`--jobs` as in the commands below')
    return (f'Wall time of each experiment, {how} (a run\'s wall time was measured '
            'when it '
            'ran; cached runs are not re-timed, so the last invocation\'s wall time can be '
            'short):\n\n' + '\n'.join(rows))


def load(out: Path, name: str) -> dict[str, Any] | None:
    p = out / name / 'results.json'
    return json.loads(p.read_text(encoding='utf-8')) if p.is_file() else None


TITLES = {'informative': '1. Informative vs uninformative prior (thesis Figs 5.14, 5.18, 5.21)',
          'wrong_priors': '2. Wrong priors (thesis Fig 5.10)',
          'localisation': '3. Localisation: extracted walls, as-is drawing, no prior (thesis '
                          'Ch. 6)',
          'optimise': '4. Choosing (p_wall, p_space) (METHOD section 8)'}


def succeeded(doc: dict[str, Any]) -> bool:
    """Whether an experiment's last invocation has any successful run to report."""
    return bool(doc.get('models') if doc.get('experiment') == 'optimise' or 'models' in doc
                else doc.get('rows'))


def nothing_succeeded(out: Path, name: str, doc: dict[str, Any]) -> str:
    """One line: the experiment has no successful run, why, and what to run."""
    failed = doc.get('failed') or []
    why = f"{len(failed)} failed, the first: {failed[0].removeprefix('FAILED  ')}" if failed \
        else 'no runs'
    inv = invocation(doc)
    blds = inv.get('buildings') or doc.get('buildings_given') or []
    seeds = ' '.join(str(x) for x in inv.get('seeds', doc.get('seeds', [])))
    where = f" in {inv['cwd']}" if inv.get('cwd') else ''
    return (f'{name}: no successful run in {out / name / "results.json"} ({why}); fix that and '
            f'run `prior-slam experiments {name}' + (f' --seeds {seeds}' if seeds else '')
            + (f' --buildings {" ".join(blds)}' if blds else '')
            + f' --out {inv.get("out") or out}`{where} again')


def savefig(fig: Any, name: str) -> str:
    path = IMAGES / name
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, bbox_inches='tight', format='png')
    import matplotlib.pyplot as plt

    plt.close(fig)
    return f'images/{name}'


def mean_sd(values: list[float]) -> str:
    a = np.asarray(values, dtype=np.float64)
    if len(a) == 0:
        return 'n/a'
    return f'{a.mean():.3f}' if len(a) == 1 else f'{a.mean():.3f} ± {a.std(ddof=1):.3f}'


def group(rows: list[dict[str, Any]], *keys: str) -> dict[tuple, list[dict[str, Any]]]:
    out: dict[tuple, list[dict[str, Any]]] = {}
    for r in rows:
        out.setdefault(tuple(r[k] for k in keys), []).append(r)
    return dict(sorted(out.items()))


def failures(doc: dict[str, Any]) -> str:
    f = doc.get('failed') or []
    return '' if not f else '\nFailed runs (reported, the rest finished):\n\n' + '\n'.join(
        f'- `{x}`' for x in f) + '\n'


# -------------------------------------------------------------------------------- sections

def registration_table(rows: list[dict[str, Any]]) -> str:
    """How far the registered drawing is from the exact placement, per building (0.05 m)."""
    fine = [r for r in rows if r['resolution'] == 0.05 and 'registration' in r]
    if not fine:
        return ''
    from prior_slam.core.registration import RegistrationConfig

    text = ['How far the drawing is off (0.05 m grid): the misplacement by eye and what the '
            f'registration to the first {RegistrationConfig().scans} scans (odometry poses) '
            'leaves, as the mean '
            '(largest) displacement of the drawing\'s wall cells in the explored region and '
            'over the whole drawing, and the rotation. A refused registration keeps the '
            'drawing as placed (its row then repeats the misplacement). Inliers: the end '
            'points within 0.1 m of a prior wall before / after. The last column is the same '
            'fit from the true poses, held (what the fit leaves when the poses are exact). '
            'Mean over seeds.', '',
            '| building | readings/pose | misplaced: explored walls (m) | misplaced: yaw (deg) '
            '| registered: explored walls mean (max) (m) | registered: whole drawing (m) | '
            'registered: yaw left (deg) | refused | inliers before / after | sd (m / deg) | '
            'fit from the true poses: explored walls (m) / yaw (deg) |',
            '|---|---|---|---|---|---|---|---|---|---|---|']
    for (b, n), rs in group(fine, 'building', 'readings').items():
        regs = [r['registration'] for r in rs]
        mis = [x['misregistration'] for x in regs]
        res = [x['residual'] for x in regs]
        ok = [x['correction']['diagnostics'] for x in regs if 'correction' in x]
        refused = [x['refused'] for x in regs if 'refused' in x]
        inl = (f"{np.mean([d['inlier_fraction_before'] for d in ok]):.2f} / "
               f"{np.mean([d['inlier_fraction_after'] for d in ok]):.2f}" if ok else 'n/a')
        sd = (f"{np.mean([d['sd_shift'] for d in ok]):.3f} / "
              f"{np.mean([d['sd_yaw_deg'] for d in ok]):.2f}" if ok else 'n/a')
        tp = [x['residual_true_poses'] for x in regs if 'residual_true_poses' in x]
        tps = (f"{np.mean([x['explored_wall_shift_mean'] for x in tp]):.3f} / "
               f"{np.mean([abs(x['yaw_deg']) for x in tp]):.2f}" if tp else 'refused')
        text.append(
            f"| {b} | {n} | {np.mean([x['explored_wall_shift_mean'] for x in mis]):.3f} | "
            f"{np.mean([abs(x['yaw_deg']) for x in mis]):.2f} | "
            f"{np.mean([x['explored_wall_shift_mean'] for x in res]):.3f} "
            f"({np.max([x['explored_wall_shift_max'] for x in res]):.3f}) | "
            f"{np.mean([x['wall_shift_mean'] for x in res]):.3f} | "
            f"{np.mean([abs(x['yaw_deg']) for x in res]):.2f} | {len(refused)} of {len(regs)} | "
            f'{inl} | {sd} | {tps} |')
    reasons = sorted({r['registration']['refused'] for r in fine
                      if 'refused' in r['registration']})
    if reasons:
        text += ['', 'Refusals: ' + '; '.join(f'"{x}"' for x in reasons) + '.']
    return '\n'.join(text)


def fit_res(rows: list[dict[str, Any]]) -> float:
    """The registrations' fit grid as a fraction of the prior's cell (common.FIT_FRACTION)."""
    got = {round(r['registration']['fit_resolution'] / r['resolution'], 4) for r in rows
           if 'fit_resolution' in r.get('registration', {})}
    if len(got) != 1:
        msg = f'registrations fitted at {sorted(got)} of the cell size, expected one fraction'
        raise ValueError(msg)
    return got.pop()


def fit_of(rows: list[dict[str, Any]]) -> str:
    f = fit_res(rows)
    return {0.5: 'half', 0.25: 'a quarter', 0.125: 'an eighth'}.get(f, f'{f:g}')


def section_informative(doc: dict[str, Any]) -> str:
    import matplotlib.pyplot as plt

    from prior_slam.core.registration import RegistrationConfig

    rows = doc['rows']
    first = RegistrationConfig().scans
    text = ['## 1. Informative vs uninformative prior (thesis Figs 5.14, 5.18, 5.21)', '',
            f"Known-pose mapping, accurate ISM (0.9/0.1), prior p_wall 0.2 / p_space 0.9; "
            f"seeds {doc['seeds']}; wall time {doc['wall_s']:.0f} s (last invocation; see the "
            "wall-time table). "
            'Four priors per run: the drawing placed exactly (**exact**; in simulation the '
            'building is built from its drawing, so this prior IS the truth), the drawing '
            'placed by eye, 0.1 m and 1.5 deg off (**misregistered**, the situation of a '
            f'real drawing), that drawing registered to the run\'s first {first} scans with a '
            'hit at their odometry poses from the true start (**registered**, `prior-slam '
            f'register --fit-prior` with its defaults: fitted on the same drawing at '
            f'{fit_of(rows)} of the cell size, the correction moving the prior; what a user who '
            'places the drawing by eye gets, the '
            'honest comparison; its series start from the registered prior, which a user has '
            'only after those scans, so over the first scans the time-averaged F2 flatters '
            'it), and 0.5 everywhere (**uninformative**). '
            'F2 on the cells the tour explored (the whole building on a full tour). '
            'Cells: mean ± sd over seeds.', '',
            '| building | readings/pose | grid (m) | scans | final F2 exact | '
            'final F2 misregistered | final F2 registered | final F2 uninformative | '
            'gain misregistered (final) | gain registered (final) | '
            'time-avg F2 exact | time-avg F2 misregistered | time-avg F2 registered | '
            'time-avg F2 uninformative | gain misregistered (time-avg) | '
            'gain registered (time-avg) | gain exact (final) |',
            '|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|']

    def pct(rs: list[dict[str, Any]], key: str) -> str:
        rel = np.mean([r[key]['relative'] for r in rs]) * 100
        pts = np.mean([r[key]['points'] for r in rs])
        return f'{rel:+.0f}% ({pts:+.3f})'

    for (b, n, res), rs in group(rows, 'building', 'readings', 'resolution').items():
        text.append(f"| {b} | {n} | {res} | {int(np.mean([r['scans'] for r in rs]))} | "
                    f"{mean_sd([r['final_informative'] for r in rs])} | "
                    f"{mean_sd([r['final_misregistered'] for r in rs])} | "
                    f"{mean_sd([r['final_registered'] for r in rs])} | "
                    f"{mean_sd([r['final_uninformative'] for r in rs])} | "
                    f"{pct(rs, 'gain_final_misregistered')} | "
                    f"{pct(rs, 'gain_final_registered')} | "
                    f"{mean_sd([r['mean_informative'] for r in rs])} | "
                    f"{mean_sd([r['mean_misregistered'] for r in rs])} | "
                    f"{mean_sd([r['mean_registered'] for r in rs])} | "
                    f"{mean_sd([r['mean_uninformative'] for r in rs])} | "
                    f"{pct(rs, 'gain_mean_misregistered')} | "
                    f"{pct(rs, 'gain_mean_registered')} | {pct(rs, 'gain_final')} |")
    text += ['', registration_table(rows)]
    # how often each true wall cell is observed (0.05 m grid)
    text += ['', 'How many scans observe each true wall cell (0.05 m grid, seed '
             f"{doc['seeds'][0]}): the thesis's \"1 reading per pose\" sees each cell once or "
             'twice.', '',
             '| building | readings/pose | wall cells | never seen | 1 | 2 | 3-5 | >5 | '
             'median (seen cells) |', '|---|---|---|---|---|---|---|---|---|']
    for (b, n), rs in group([r for r in rows if r['resolution'] == 0.05
                             and r['seed'] == doc['seeds'][0]], 'building', 'readings').items():
        w = rs[0]['wall_observations']
        h = w['histogram']
        text.append(f"| {b} | {n} | {w['cells']} | {h['0']} | {h['1']} | {h['2']} | "
                    f"{h['3-5']} | {h['>5']} | {w['median_seen']:.0f} |")
    sel = [r for r in rows if r['resolution'] == 0.05 and r['seed'] == doc['seeds'][0]]
    blds = sorted({r['building'] for r in sel})
    if sel:
        fig, axes = plt.subplots(1, len(blds), figsize=(3.6 * len(blds), 3.2), squeeze=False)
        for ax, b in zip(axes[0], blds, strict=True):
            for r in sel:
                if r['building'] != b:
                    continue
                ls = '-' if r['readings'] == 1 else '--'
                n = r['readings']
                ax.plot(r['series_informative'], ls, color='tab:green', lw=1,
                        label=f'exact {n}/pose')
                ax.plot(r['series_misregistered'], ls, color='tab:blue',
                        label=f'misregistered {n}/pose')
                ax.plot(r['series_registered'], ls, color='tab:purple',
                        label=f'registered {n}/pose')
                ax.plot(r['series_uninformative'], ls, color='tab:red',
                        label=f'uninformative {n}/pose')
            ax.set_title(b)
            ax.set_xlabel('map update (scan)')
            ax.set_ylabel('F2')
            ax.set_ylim(0, 1.02)
            ax.legend(fontsize=6)
        text += ['', f'![F2 over time]({savefig(fig, "results_informative_f2.png")})']
    text += ['', '**Against the paper.** ']
    arena = [r for r in rows if r['building'] == 'arena' and r['readings'] == 1
             and r['resolution'] == 0.05]
    if arena:
        g = np.mean([r['gain_final_misregistered']['relative'] for r in arena]) * 100
        gm = np.mean([r['gain_mean_misregistered']['relative'] for r in arena]) * 100
        ge = np.mean([r['gain_final']['relative'] for r in arena]) * 100
        gr = np.mean([r['gain_final_registered']['relative'] for r in arena]) * 100
        grm = np.mean([r['gain_mean_registered']['relative'] for r in arena]) * 100
        res_a = [r['registration']['residual'] for r in arena]
        per_seed = [r['gain_final_registered']['relative'] * 100 for r in arena]
        text[-1] += (f'Target (>20% F2 gain on the arena with 1 reading per pose, 0.05 m): '
                     f"{'met' if gr > 20 else 'missed'} with the registered drawing, "
                     f'{gr:+.0f}% on the final F2 and {grm:+.0f}% on the time-averaged F2 '
                     f"({', '.join(f'{x:+.0f}%' for x in per_seed)} "
                     f'per seed; the registration leaves the explored walls '
                     f"{np.mean([x['explored_wall_shift_mean'] for x in res_a]):.3f} m and "
                     f"{np.mean([abs(x['yaw_deg']) for x in res_a]):.2f} deg off on average, "
                     f'against 0.1 m and 1.5 deg placed by eye). '
                     f"The drawing placed by eye: {'met' if g > 20 else 'missed'}, {g:+.0f}% "
                     f'final and {gm:+.0f}% time-averaged; the exact drawing {ge:+.0f}%, but '
                     'that prior is the truth itself. ')
        true_a = [r['registration']['residual_true_poses'] for r in arena
                  if 'residual_true_poses' in r['registration']]
        if true_a:
            text[-1] += ('The same fit from the true poses, held, leaves '
                         f"{np.mean([x['explored_wall_shift_mean'] for x in true_a]):.3f} m and "
                         f"{np.mean([abs(x['yaw_deg']) for x in true_a]):.2f} deg: the rest is "
                         'what the first scans\' odometry (it drifts by degrees while the '
                         'robot turns on the spot) and the anchoring on the first scan cost. ')
        if gr <= 20:
            text[-1] += ('Why the registered drawing falls short of 20%: a prior wall that '
                         'is off by part of a 0.05 m cell along some walls still costs F2, '
                         'as for the misregistered drawing (the prior says space on true wall '
                         'cells it missed, which one accurate hit only brings back to 0.5, and '
                         'its own wall cells behind a seen face are never observed and stay '
                         'false positives), while the exact drawing gains '
                         f'{ge:+.0f}% because it is the truth. ')
    text[-1] += own_target(rows)
    fine = [r for r in rows if r['resolution'] == 0.05]
    wins = sum(r['final_misregistered'] > r['final_uninformative'] for r in fine)
    wins_m = sum(r['mean_misregistered'] > r['mean_uninformative'] for r in fine)
    wins_r = sum(r['final_registered'] > r['final_uninformative'] for r in fine)
    better = sum(r['final_registered'] > r['final_misregistered'] for r in fine)
    worse = sum(r['final_registered'] < r['final_misregistered'] for r in fine)
    text[-1] += (f'On the 0.05 m grid the misregistered prior ends above the uninformative one '
                 f'in {wins} of {len(fine)} runs and is above it on the time-averaged F2 in '
                 f'{wins_m} of {len(fine)}; the registered prior ends above the uninformative '
                 f'one in {wins_r} of {len(fine)}, and above the misregistered one in {better} '
                 f'(below it in {worse}). ')
    by_n = {n: np.mean([r['gain_final_misregistered']['points'] for r in fine
                        if r['readings'] == n]) for n in sorted({r['readings'] for r in fine})}
    if len(by_n) > 1:
        text[-1] += ('Final-F2 gain in points by readings per pose (mean over buildings): '
                     + ', '.join(f'{n}/pose {v:+.3f}' for n, v in by_n.items())
                     + ('; larger with 1 reading per pose, as the paper found. '
                        if by_n.get(1, 0) > by_n.get(3, 0) else
                        '; not larger with 1 reading per pose here. The misregistered prior '
                        'says space (p_space 0.9, log-odds -2.20) on part of the true walls, '
                        'and one hit of the accurate ISM (+2.20) only brings such a cell back '
                        'to 0.5, scored as not a wall: at 1 reading per pose those cells need '
                        'a second stop to see them, at 3 they are walls after one stop. The '
                        'paper\'s larger gain at 1 reading per pose is the uninformative map '
                        'doing worse with fewer readings; here the uninformative map changes '
                        'little between 1 and 3 (a simulated reading repeats the same view). '))
    coarse = [r for r in rows if r['resolution'] > 0.05]
    if coarse:
        ce = np.mean([r['gain_final']['points'] for r in coarse])
        cm = np.mean([r['gain_final_misregistered']['points'] for r in coarse])
        def unseen_share(rs: list[dict[str, Any]]) -> float:
            return float(np.mean([r['wall_observations']['histogram']['0']
                                  / max(1, r['wall_observations']['cells']) for r in rs]) * 100)

        ac = [r for r in coarse if r['building'] == 'arena']
        af = [r for r in fine if r['building'] == 'arena']
        un_c = unseen_share(ac or coarse)
        un_f = unseen_share(af or fine)
        where = 'on the arena' if ac else 'over these buildings'
        sel = ac or coarse
        below = sum(r['final_misregistered'] < r['final_uninformative'] for r in sel)
        text[-1] += (f'On the 0.1 m grid the exact prior gains {ce:+.3f} points on the final F2 '
                     f'and the misregistered one {cm:+.3f} (mean over buildings); {where} '
                     f'the misregistered prior ends below the uninformative one in {below} of '
                     f'{len(sel)} runs. '
                     f'What the coarse grid does to the prior: {where} {un_c:.0f}% '
                     f'of the true wall cells are never observed at 0.1 m against {un_f:.0f}% '
                     'at 0.05 m; where the robot sees a face of nearly every 0.1 m wall cell, '
                     'the uninformative map recovers nearly every wall, '
                     'while a prior wall placed one cell off behind a seen face is never '
                     'observed and stays a false positive. ')
        cr = np.mean([r['gain_final_registered']['points'] for r in coarse])
        done_c = [r['registration']['residual']['explored_wall_shift_mean'] for r in coarse
                  if 'correction' in r['registration']]
        done_f = [r['registration']['residual']['explored_wall_shift_mean'] for r in fine
                  if 'correction' in r['registration']]
        true_c = [r['registration']['residual_true_poses']['explored_wall_shift_mean']
                  for r in coarse if 'residual_true_poses' in r['registration']]
        true_f = [r['registration']['residual_true_poses']['explored_wall_shift_mean']
                  for r in fine if 'residual_true_poses' in r['registration']]
        if done_c and done_f and true_c and true_f:
            text[-1] += (f'The registered prior gains {cr:+.3f} points there, '
                         f"{'less' if cr < cm else 'more'} than the misregistered one: "
                         'registered for the 0.1 m grid (the fit on the drawing at '
                         f'{0.1 * fit_res(coarse):g} m), '
                         f'the drawing is left {np.mean(done_c):.3f} m off on the explored '
                         f'walls (mean over the registered runs; {np.mean(done_f):.3f} m for '
                         f'the 0.05 m grid, fitted at {0.05 * fit_res(fine):g} m; the same fits '
                         'from the true '
                         f'poses, held, leave {np.mean(true_c):.3f} m and '
                         f'{np.mean(true_f):.3f} m): a cell is a wall wherever any wall pixel '
                         'falls in it, so a grid\'s wall faces lie up to a cell from the drawn '
                         'ones and a fit inherits part of that; hence `--fit-prior` at '
                         f'{fit_of(fine)} of the cell size. ')
    unseen = [r['wall_observations']['histogram']['0'] / max(1, r['wall_observations']['cells'])
              for r in arena]
    uni = [r['final_uninformative'] for r in fine if r['building'] == 'arena'] or [
        r['final_uninformative'] for r in fine]
    if unseen and uni:
        text[-1] += (f'Why the numbers differ from the thesis\'s 0.4 vs 0.2: the uninformative '
                     f'map of the arena ends at {min(uni):.2f}-{max(uni):.2f} on the 0.05 m '
                     'grid, because the simulated Kinect sees every wall face it faces at full '
                     'density and the tour visits every room, while the thesis scored a real '
                     'building (clutter, glass, a sparse 20-row strip). The gain comes mostly '
                     'from the wall cells no scan ever observes (the far faces and insides of '
                     f'walls: {100 * np.mean(unseen):.0f}% of the arena\'s wall cells at 1 '
                     'reading per pose, see the table above), which only a prior supplies.')
        present = {r['building'] for r in rows}
        if any(b.startswith('mlstruct_') for b in present):
            text[-1] += (' On the MLSTRUCT floor the 90 s partial tour takes few scans and sees '
                         'a few dozen wall cells of the region it explores, so the '
                         'uninformative map stays near 0 and the relative gains there are '
                         'large and say little.')
        whole = [n for b, n in (('office', 'the office'), ('wrs_arena', 'the WRS arena'))
                 if b in present]
        if whole:
            both = ' and '.join(whole)
            text[-1] += (f" {both[0].upper() + both[1:]}, toured whole, "
                         f"sit{'s' if len(whole) == 1 else ''} between.")
    return '\n'.join(text) + '\n' + failures(doc)


def own_target(rows: list[dict[str, Any]]) -> str:
    """The thesis's target (>20% final-F2 gain, 1 reading per pose, 0.05 m) on each of the
    user's own buildings, in its own figures."""
    text = ''
    for (b,), rs in group([r for r in rows if users(r['building']) and r['readings'] == 1
                           and r['resolution'] == 0.05], 'building').items():
        def rel(key: str) -> float:
            return float(np.mean([r[key]['relative'] for r in rs]) * 100)

        def pts(key: str) -> float:
            return float(np.mean([r[key]['points'] for r in rs]))

        gr, g = rel('gain_final_registered'), rel('gain_final_misregistered')
        text += (f'{b} (your building), 1 reading per pose, 0.05 m, {len(rs)} seed(s): the '
                 f'registered drawing gains {gr:+.0f}% ({pts("gain_final_registered"):+.3f} '
                 f'points) on the final F2 and {rel("gain_mean_registered"):+.0f}% on the '
                 f"time-averaged F2, {'above' if gr > 20 else 'not above'} the thesis's 20%; "
                 f'the drawing placed by eye {g:+.0f}% ({pts("gain_final_misregistered"):+.3f}'
                 f"), {'above' if g > 20 else 'not above'} 20%; the exact drawing "
                 f"{rel('gain_final'):+.0f}%, but that prior is the truth itself (the building "
                 'is simulated from its drawing). ')
    return text


def section_wrong(doc: dict[str, Any]) -> str:
    import matplotlib.pyplot as plt

    rows = doc['rows']
    variants = doc['variants']
    text = ['## 2. Wrong priors (thesis Fig 5.10)', '',
            f"Walls edited in the plan's wall mask before the prior is built; known-pose "
            f"mapping, 1 reading per pose, 0.05 m; seeds {doc['seeds']}; "
            f"wall time {doc['wall_s']:.0f} s.", '',
            '| building | ' + ' | '.join(variants) + ' |', '|---|' + '---|' * len(variants)]
    for (b,), rs in group(rows, 'building').items():
        cells = [f"{mean_sd([r[v]['final'] for r in rs])} / "
                 f"{mean_sd([r[v]['mean'] for r in rs])}" for v in variants]
        text.append(f'| {b} | ' + ' | '.join(cells) + ' |')
    text += ['', 'Cells: final F2 / time-averaged F2.']
    if rows:
        r = rows[0]
        fig, ax = plt.subplots(figsize=(5.5, 3.2))
        for v in variants:
            ax.plot(r[v]['series'], label=v)
        ax.set_title(f"{r['building']}, seed {r['seed']}")
        ax.set_xlabel('map update (scan)')
        ax.set_ylabel('F2')
        ax.set_ylim(0, 1)
        ax.legend(fontsize=7)
        text += ['', f'![wrong priors]({savefig(fig, "results_wrong_priors.png")})']
    worse = []
    for rs in group(rows, 'building').values():
        u = np.mean([r['uninformative']['mean'] for r in rs])
        for v in variants[:-1]:
            if np.mean([r[v]['mean'] for r in rs]) < u:
                worse.append(f"{rs[0]['building']}/{v}")
    text += ['', '**Against the paper.** The thesis found every wrong prior still better than '
             'the uninformative one. ' + (
                 'Here too: every edited prior beats the uninformative prior on the '
                 'time-averaged F2.' if not worse else
                 'Here the time-averaged F2 falls below the uninformative prior for '
                 + ', '.join(worse) + ': a prior wall that is not there stays a false '
                 'positive until the robot sees the cell free, and a missing section costs '
                 'recall only where the robot never looks.')]
    return '\n'.join(text) + '\n' + failures(doc)


def section_localisation(doc: dict[str, Any]) -> str:
    rows = doc['rows']
    text = ['## 3. Localisation: extracted walls, as-is drawing, no prior (thesis Ch. 6)', '',
            f"`prior-slam slam` (prior_slam.offline.run_slam with config/fastslam.yaml; the "
            f"motion proposal of the thesis and the scan-matched one) over the simulated "
            f"odometry and Kinect scans (3 readings per pose) from the true start; "
            f"ATE in metres (unaligned: the prior fixes the map frame); seeds {doc['seeds']}; "
            f"wall time {doc['wall_s']:.0f} s.", '',
            '| building | proposal | prior | ATE (m) | ATE aligned (m) | odometry ATE aligned '
            '(m) | updates |', '|---|---|---|---|---|---|---|']
    for (b, prop, pr), rs in group(rows, 'building', 'proposal', 'prior').items():
        text.append(f"| {b} | {prop} | {pr} | {mean_sd([r['ate']['rmse'] for r in rs])} | "
                    f"{mean_sd([r['ate_aligned']['rmse'] for r in rs])} | "
                    f"{mean_sd([r['odometry_ate_aligned']['rmse'] for r in rs])} | "
                    f"{int(np.mean([r['updates'] for r in rs]))} |")
    text += ['', '**Against the paper.** The thesis found the extracted-walls prior localises '
             'much better than the drawing as-is (text, door arcs and furniture read as walls) '
             'and far better than no prior.']
    ext_vs_asis, any_vs_none, beats_odo, total = 0, 0, 0, 0
    for (b, prop), rs in group(rows, 'building', 'proposal').items():
        ate = {k: np.mean([r['ate']['rmse'] for r in v])
               for (k,), v in group(rs, 'prior').items()}
        odo = np.mean([r['odometry_ate_aligned']['rmse'] for r in rs])
        if {'extracted', 'as_is', 'none'} <= set(ate):
            total += 1
            ext_vs_asis += ate['extracted'] < ate['as_is']
            any_vs_none += min(ate['extracted'], ate['as_is']) < ate['none']
            beats_odo += ate['extracted'] < odo
        best = min(ate, key=ate.get)
        text[-1] += (f" {b}, {prop}: best {best} (" + ', '.join(
            f'{k} {v:.3f}' for k, v in sorted(ate.items())) + f' m; odometry {odo:.3f} m).')
    if total:
        text[-1] += (f' Over the {total} building x proposal cases: the extracted prior beats the '
                     f'as-is drawing in {ext_vs_asis}, a prior beats no prior in {any_vs_none}, '
                     f'and the extracted prior beats raw odometry (aligned) in {beats_odo}. ')
        present = {r['building'] for r in rows}
        clean = [b for b in ('arena', 'office') if b in present]
        if clean:
            text[-1] += (f"The bundled drawings ({', '.join(clean)}) are clean (the as-is and "
                         'extracted priors are nearly the same grid), so there their '
                         "difference is run-to-run noise; the thesis's effect can only show on "
                         + ('the dataset drawings, whose' if any(
                             b == 'wrs_arena' or b.startswith('mlstruct_') for b in present)
                            else 'a drawing whose')
                         + ' labels, dimension lines and door arcs the as-is prior '
                         'turns into walls the simulated building (built from the extracted '
                         'walls) does not have. ')
        own = sorted(b for b in present if users(b))
        if own:
            text[-1] += (f"On your building{'s' if len(own) > 1 else ''} ({', '.join(own)}) "
                         'the as-is and extracted priors differ only where the wall extraction '
                         'drops ink of the drawing (text, dimension lines, door arcs); on a '
                         'clean drawing their difference is run-to-run noise. ')
        text[-1] += ('The simulated odometry is nearly exact over a short tour, so the filter '
                     'has little to correct; the unaligned ATE is the figure a user sees, since '
                     'the prior fixes the map frame.')
    starved = group([r for r in rows if r['updates'] * 4 < r['scans']], 'building')
    for (b,), rs in starved.items():
        kinds: dict[str, int] = {}
        for r in rs:
            for k, v in (r.get('dropped') or {}).items():
                kinds[k] = kinds.get(k, 0) + int(v)
        text[-1] += (f' {b}: the filter made only {int(np.mean([r["updates"] for r in rs]))} '
                     f'updates from {int(np.mean([r["scans"] for r in rs]))} scans (refused, '
                     f'over its runs: ' + ', '.join(f'{k} {v}' for k, v in sorted(kinds.items()))
                     + '): the partial tour crosses open space where the Kinect sees nothing '
                     'within range, so most scans hold no usable reading; the filter follows '
                     'the odometry through them (its particles moved by it, with motion noise, '
                     'each time it passes the travel gate), and the few scans it can use see '
                     'little of '
                     'the prior, so these rows say little about the prior (over them the '
                     f"filter's aligned ATE is {np.mean([r['ate_aligned']['rmse'] for r in rs]):.3f}"
                     f" m, the odometry's {np.mean([r['odometry_ate_aligned']['rmse'] for r in rs]):.3f}"
                     ' m: a few updates on sparse views move the estimate more than they '
                     'correct it).')
    return '\n'.join(text) + '\n' + failures(doc)


def section_optimise(doc: dict[str, Any]) -> str:
    import matplotlib.pyplot as plt

    text = ['## 4. Choosing (p_wall, p_space) (METHOD section 8)', '',
            f"Every pair of a 0.05 grid over the unit square (441 pairs), scored by final and "
            f"time-averaged F2 on every scenario; seeds {doc['seeds']}; wall time "
            f"{doc['wall_s']:.0f} s. Priors of exactly 0 or 1 are kept to [0.01, 0.99] during "
            f"the sweep (infinite log-odds otherwise).", '',
            '| ISM | scenarios | optimum (p_wall / p_space) | tied optimal region | paper | '
            'distance | Pareto size | sweep of 441 pairs (s) | ISM precompute (s) |',
            '|---|---|---|---|---|---|---|---|---|']
    for model, m in doc['models'].items():
        verdict = 'within 0.1' if m['distance_to_paper'] <= 0.1 + 1e-9 else 'missed'
        reg = m['tied_region']
        blds = sorted({x.split()[0] for x in m['scenarios']})
        scen = (f"{len(m['scenarios'])}: {', '.join(blds)} x readings x placement"
                if len(m['scenarios']) > 4 else ', '.join(m['scenarios']))
        text.append(f"| {model} | {scen} | {m['best'][0]:.2f} / "
                    f"{m['best'][1]:.2f} | p_wall {reg['p_wall'][0]:.2f}-{reg['p_wall'][1]:.2f}, "
                    f"p_space {reg['p_space'][0]:.2f}-{reg['p_space'][1]:.2f} | "
                    f"{m['paper'][0]} / {m['paper'][1]} | "
                    f"{m['distance_to_paper']:.2f} ({verdict}) | {len(m['front'])} | "
                    f"{m['sweep_s']:.2f} | {m['precompute_s']:.2f} |")
    models = list(doc['models'])
    if models:
        fig, axes = plt.subplots(1, len(models), figsize=(5 * len(models), 4), squeeze=False)
        for ax, model in zip(axes[0], models, strict=True):
            m = doc['models'][model]
            score = np.asarray(m['score'])
            im = ax.imshow(score.T, origin='lower', extent=(-0.025, 1.025, -0.025, 1.025),
                           cmap='viridis', aspect='equal')
            front = np.asarray([f[:2] for f in m['front']])
            ax.scatter(front[:, 0], front[:, 1], s=10, c='white', label='Pareto')
            ax.scatter([m['best'][0]], [m['best'][1]], marker='*', s=120, c='red',
                       label='optimum')
            ax.scatter([m['paper'][0]], [m['paper'][1]], marker='x', s=80, c='orange',
                       label='paper')
            ax.set_xlabel('p_wall (P(empty) of a wall cell)')
            ax.set_ylabel('p_space (P(empty) of free space)')
            ax.set_title(f'{model} ISM: mean of all F2 objectives')
            ax.legend(fontsize=7, loc='lower right')
            fig.colorbar(im, ax=ax, shrink=0.8)
        text += ['', f'![heat maps]({savefig(fig, "results_optimise_heatmap.png")})']
        for model in models:
            m = doc['models'][model]
            top = ', '.join(f'{a:.2f}/{b:.2f}' for a, b, _ in m['front'][:8])
            text.append(f'\nPareto shortlist ({model}, best 8 by mean objective): {top}.')
    text += ['', 'Within the pairs the method means (p_wall < 0.5 < p_space: a wall cell more '
             'likely occupied than not, free space more likely empty), and per placement of '
             'the drawing:', '',
             '| ISM | optimum, admissible pairs | distance to paper | tied region | '
             'Pareto size | optimum, exact drawing only | optimum, misregistered only | '
             'optimum, registered only |',
             '|---|---|---|---|---|---|---|---|']
    for model, m in doc['models'].items():
        a = m.get('admissible')
        if not a:
            continue
        reg = a['tied_region']
        bp = m.get('by_placement', {})

        def opt(k: str) -> str:
            if k not in bp:
                return 'n/a'
            r = bp[k]['tied_region']
            d = float(np.hypot(bp[k]['best'][0] - m['paper'][0],
                               bp[k]['best'][1] - m['paper'][1]))
            return (f"{bp[k]['best'][0]:.2f} / {bp[k]['best'][1]:.2f} (p_wall "
                    f"{r['p_wall'][0]:.2f}-{r['p_wall'][1]:.2f}, p_space "
                    f"{r['p_space'][0]:.2f}-{r['p_space'][1]:.2f}; {d:.2f} from the paper)")

        text.append(f"| {model} | {a['best'][0]:.2f} / {a['best'][1]:.2f} | "
                    f"{a['distance_to_paper']:.2f} | p_wall {reg['p_wall'][0]:.2f}-"
                    f"{reg['p_wall'][1]:.2f}, p_space {reg['p_space'][0]:.2f}-"
                    f"{reg['p_space'][1]:.2f} | {len(a['front'])} | {opt('exact')} | "
                    f"{opt('misregistered')} | {opt('registered')} |")
    for model, m in doc['models'].items():
        a = m.get('admissible')
        if a:
            top = ', '.join(f'{x:.2f}/{y:.2f}' for x, y, _ in a['front'][:10])
            text.append(f'\nPareto shortlist, admissible pairs ({model}, best 10 by mean '
                        f'objective): {top}.')
    text += ['', '**Against the paper.** The paper reports a narrow optimum at about 0.2 / 1 for '
             'the accurate ISM and 0.4 / 0.75 for the weak one.']
    for model, m in doc['models'].items():
        a = m.get('admissible', m)
        d = a['distance_to_paper']
        text[-1] += (f" {model}: over the whole square {m['best'][0]:.2f} / {m['best'][1]:.2f}"
                     f" ({m['distance_to_paper']:.2f} from the paper's); among admissible "
                     f"pairs {a['best'][0]:.2f} / {a['best'][1]:.2f}, {d:.2f} from the "
                     f"paper's ({'within' if d <= 0.1 + 1e-9 else 'outside'} 0.1).")
    bp = {model: m.get('by_placement', {}) for model, m in doc['models'].items()}
    for model, places in bp.items():
        if places:
            text[-1] += (f' {model}, per placement: ' + '; '.join(
                f"{k} drawing {v['best'][0]:.2f} / {v['best'][1]:.2f} (p_wall "
                f"{v['tied_region']['p_wall'][0]:.2f}-{v['tied_region']['p_wall'][1]:.2f})"
                for k, v in places.items()) + '.')
    verdicts = []
    for model, m in doc['models'].items():
        r = m.get('by_placement', {}).get('registered')
        if r is None:
            continue
        d = float(np.hypot(r['best'][0] - m['paper'][0], r['best'][1] - m['paper'][1]))
        verdicts.append(f"{model} ISM {r['best'][0]:.2f} / {r['best'][1]:.2f} against the "
                        f"paper's {m['paper'][0]} / {m['paper'][1]}, {d:.2f} away "
                        f"({'met' if d <= 0.1 + 1e-9 else 'missed'})")
    if verdicts:
        text[-1] += (' Target (the optimum within 0.1 of the paper\'s), for the registered '
                     'drawing (placed by eye, then registered to the first scans: the honest '
                     'realistic case): ' + '; '.join(verdicts) + '.')
        text[-1] += seed_check(doc) + overturn_text(doc)
        flat = []
        for model, m in doc['models'].items():
            whole = placement_scores(m, 'registered')
            if whole is None:
                continue
            parts = [f"{model} ISM: over all registered scenarios {whole[1]:.3f} at the "
                     f"paper's pair against {whole[0]:.3f} at the optimum"]
            for b in sorted({x.split()[0] for x in m['scenarios']}):
                one = placement_scores(m, 'registered', b)
                if one is not None:
                    parts.append(f'{b} {one[2][0]:.2f} / {one[2][1]:.2f} ({one[1]:.3f} at the '
                                 f"paper's pair against {one[0]:.3f})")
            flat.append(', '.join(parts))
        if flat:
            text[-1] += (' Why the registered optimum is where it is: the mean F2 objective '
                         '(final and time-averaged, admissible pairs), and the optimum of each '
                         'building\'s registered scenarios alone: ' + '; '.join(flat) + '.')
        left: dict[str, list[float]] = {}
        refused: set[str] = set()
        for r in doc.get('registrations', []):
            if 'refused' in r:
                refused.add(r['building'])
            else:
                left.setdefault(r['building'], []).append(
                    r['residual']['explored_wall_shift_mean'])
        if left or refused:
            text[-1] += (' The registration (sweep runs, 0.05 m) leaves the explored walls '
                         + ', '.join(f'{b} {np.mean(v):.3f} m' for b, v in sorted(left.items()))
                         + ' off on average' + (f", and is refused on {', '.join(sorted(refused))}"
                                                ' (the drawing stays as placed)'
                                                if refused else '') + '. ')
            weak_ps, strong_ps = [], []
            acc = doc['models'].get('accurate')
            for b, v in sorted(left.items()):
                one = placement_scores(acc, 'registered', b) if acc else None
                if one is not None:
                    (weak_ps if one[2][1] <= 0.6 else strong_ps).append(
                        f'{b} ({np.mean(v):.3f} m, p_space {one[2][1]:.2f})')
            if weak_ps:
                text[-1] += ('With the accurate ISM the buildings whose registered scenarios '
                             'alone want a weak p_space are ' + ', '.join(weak_ps) + '; '
                             + ('those that keep a strong one are ' + ', '.join(strong_ps)
                                if strong_ps else 'none keeps a strong one')
                             + '. ')
            cells: dict[str, dict[str, list[tuple[float, float]]]] = {}
            for r in doc.get('registrations', []):
                for kind in ('registered', 'roundtrip'):
                    wc = (r.get('wall_cells') or {}).get(kind)
                    if wc and wc['exact'] and r['building'] in left:
                        cells.setdefault(kind, {}).setdefault(r['building'], []).append(
                            (wc['missing'] / wc['exact'], wc['extra'] / wc['exact']))

            def shares(kind: str) -> str:
                return ', '.join(f'{b} {100 * np.mean([c[0] for c in v]):.0f}% / '
                                 f'{100 * np.mean([c[1] for c in v]):.0f}%'
                                 for b, v in sorted(cells.get(kind, {}).items()))

            if 'registered' in cells:
                text[-1] += ('The registered prior (the misregistered grid moved back by the '
                             'correction, nearest-cell resampling, as `prior-slam register` '
                             'writes it) misses / adds these shares of the explored true wall '
                             'cells: ' + shares('registered') + '.')
                if 'roundtrip' in cells:
                    text[-1] += (' Moved back by the exact inverse instead, the resampling '
                                 'alone costs ' + shares('roundtrip') + '; the rest is the '
                                 'registration\'s residual, which at a fraction of a cell '
                                 'still moves a wall\'s edge cells into the next row.')
                text[-1] += (' A true wall in cells the prior calls space is claimed by a hit '
                             'only under a weak p_space: what pulls the registered optimum to '
                             'a weak p_space is how many wall cells the registered prior '
                             'gets wrong, not the metres alone. ')
            ex = []
            for model, m in doc['models'].items():
                e = m.get('by_placement', {}).get('exact')
                if e is not None:
                    d = float(np.hypot(e['best'][0] - m['paper'][0],
                                       e['best'][1] - m['paper'][1]))
                    ex.append(f"{model} {e['best'][0]:.2f} / {e['best'][1]:.2f}, {d:.2f} "
                              'away')
            if ex:
                text[-1] += ('Even with the drawing exact the optimum is ' + '; '.join(ex)
                             + ' from the paper\'s.')
    text[-1] += (' With the drawing placed exactly the optimum is the most confident prior '
                 '(a prior that is right should be trusted): p_space 1, and p_wall low, which '
                 'matters only for the few prior wall cells a grazing beam sees free. With the '
                 'misregistered drawing the prior is wrong along '
                 'every wall, and the best p_space drops towards 0.5: a weak p_space lets a '
                 'single hit make a wall where the prior said space (at p_space 0.9 one '
                 'accurate hit only brings the cell to 0.5). So the optimum is set by how far '
                 'the drawing is from the building, which the scenario set has to match: the '
                 "paper's 0.2 / 1 matches a drawing that is nearly right, and its narrow "
                 'optimum is a property of its building and its registration, not of the '
                 'method. The Pareto set over all scenarios is large (the exact and the '
                 'misregistered scenarios pull p_space in opposite directions), so the '
                 'shortlist, not a single pair, is the honest answer. Over the whole square, '
                 'F2 (recall weighted four times) can reward calling unseen cells occupied, '
                 'so the admissible pairs are reported beside it.')
    text += rules_block(doc)
    text += thesis_ism_block(doc)
    return '\n'.join(text) + '\n' + failures(doc)


def rules_block(doc: dict[str, Any]) -> list[str]:
    """The registered optimum under other ways of picking one pair (optimise.selection_rules)."""
    from prior_slam.experiments.optimise import RULES

    rows = {model: m['selection_rules'] for model, m in doc['models'].items()
            if m.get('selection_rules')}
    if not rows:
        return []
    models = list(rows)
    text = ['', 'How much the registered optimum depends on the rule that picks one pair from '
            'the Pareto set: the admissible pair each rule picks on the registered scenarios '
            "(distance to the paper's pair in brackets; ties: the centroid of the tied pairs):",
            '',
            '| rule | ' + ' | '.join(f'{m} ISM' for m in models) + ' |',
            '|---|' + '---|' * len(models)]
    for rule, what in RULES.items():
        cells = []
        for model in models:
            r = rows[model].get(rule)
            cells.append('n/a' if r is None else f"{r['best'][0]:.2f} / {r['best'][1]:.2f} "
                         f"({r['distance_to_paper']:.2f})")
        text.append(f'| {what} | ' + ' | '.join(cells) + ' |')
    near = {m: min(r['distance_to_paper'] for r in v.values()) for m, v in rows.items()}
    text += ['', 'Closest to the paper under any of these rules: ' + '; '.join(
        f'{m} ISM {d:.2f}' for m, d in near.items()) + ' (the target is 0.1).']
    return text


def seed_check(doc: dict[str, Any]) -> str:
    """Whether the registered optimum is seed noise: each seed's optimum alone, and the paired
    difference of the objective at the paper's pair (optimise.by_seed)."""
    parts = []
    for model, m in doc['models'].items():
        s = m.get('by_placement', {}).get('registered', {}).get('seeds')
        if not s or s.get('se_difference') is None:
            continue
        mean, se = s['mean_difference'], s['se_difference']
        noise = abs(mean) <= 2.0 * se
        best = m['by_placement']['registered']['best']
        spread = max(float(np.hypot(w - best[0], p - best[1])) for w, p in s['best'])
        parts.append(f"{model} ISM " + ', '.join(f'{w:.2f} / {p:.2f}' for w, p in s['best'])
                     + f" (seeds {', '.join(map(str, s['seeds']))}; at most {spread:.2f} from "
                     "the pooled optimum); the paper's pair scores "
                     f"{mean:+.4f} ± {se:.4f} against the optimum ("
                     + ('within seed noise' if noise else 'more than twice its standard error: '
                        'not seed noise') + ')')
    if not parts:
        return ''
    return (' Each seed\'s registered scenarios alone, and the mean objective at the paper\'s '
            'pair minus that at the optimum, paired over the seeds (mean ± standard error): '
            + '; '.join(parts) + '.')


def overturn_text(doc: dict[str, Any]) -> str:
    """The optimum and the paper's pair in readings that overturn the prior (optimise.overturn):
    pairs far apart on the unit square can make the same map."""
    parts, alike = [], []
    for model, m in doc['models'].items():
        o = m.get('overturn', {})
        if 'paper' not in o or 'optimum_registered' not in o:
            continue
        reg, pap = o['optimum_registered'], o['paper']
        parts.append(f"{model} ISM: registered optimum {reg['hits']} / {reg['frees']}, "
                     f"paper's pair (kept to [0.1, 0.9], as the paper used it) "
                     f"{pap['hits']} / {pap['frees']}")
        if reg == pap:
            alike.append(model)
    if not parts:
        return ''
    text = (' In readings that overturn the prior on a cell a scan sees wholly hit or wholly free '
            '(hits that make prior space a wall / free readings that unmake a prior wall; '
            '`optimise.overturn`): ' + '; '.join(parts) + '.')
    if alike:
        text += (f" For the {' and the '.join(alike)} ISM the two pairs classify every such "
                 'cell alike after every scan: their objectives differ only through the cells '
                 'scans see partly (a fraction of the ISM\'s strength) and the log-odds clamp, '
                 'so there the distance on the unit square overstates how differently they map.')
    differ = [k for k in doc['models'] if k not in alike and 'overturn' in doc['models'][k]]
    if differ:
        text += (f" For the {' and the '.join(differ)} ISM they differ in kind: the paper's "
                 'pair needs more readings to overturn the prior (a prior that is trusted more), '
                 'which the registered scenarios here do not reward.')
    return text


def thesis_ism_block(doc: dict[str, Any]) -> list[str]:
    """The same sweep with the thesis's literal inverse sensor model (beyond hits marked)."""
    lit = doc.get('thesis_ism') or {}
    if not lit:
        return []

    def at(m: dict[str, Any], best: list[float]) -> str:
        d = float(np.hypot(best[0] - m['paper'][0], best[1] - m['paper'][1]))
        return f"{best[0]:.2f} / {best[1]:.2f} ({d:.2f})"

    out = ['', "With the thesis's literal inverse sensor model (the cells beyond each hit "
           'marked occupied too, up to the usable range: `thesis_exact` 0.9/0.1 and '
           '`thesis_exact_weak` 0.8/0.2, METHOD section 4), on the same runs and scenarios '
           '(admissible pairs; distance to the paper\'s pair in brackets):', '',
           '| ISM | paper | optimum, all scenarios | exact drawing only | misregistered only '
           '| registered only | Pareto size |', '|---|---|---|---|---|---|---|']
    for model, m in lit.items():
        a = m['admissible']
        bp = m.get('by_placement', {})
        cells = [at(m, bp[k]['best']) if k in bp else 'n/a'
                 for k in ('exact', 'misregistered', 'registered')]
        out.append(f"| {model} | {m['paper'][0]} / {m['paper'][1]} | {at(m, a['best'])} | "
                   + ' | '.join(cells) + f" | {len(a['front'])} |")
    sound = doc.get('models', {})
    pairs = [(lm, sm) for lm, sm in (('thesis_exact', 'accurate'), ('thesis_exact_weak', 'weak'))
             if lm in lit and sm in sound]
    if pairs:
        parts = []
        for lm, sm in pairs:
            la, sa = lit[lm]['admissible'], sound[sm]['admissible']
            parts.append(f"{sm} strength: {sa['best'][0]:.2f} / {sa['best'][1]:.2f} with the "
                         f"sound model, {la['best'][0]:.2f} / {la['best'][1]:.2f} with the "
                         f"literal one ({la['distance_to_paper']:.2f} from the paper's, "
                         f"{'within' if la['distance_to_paper'] <= 0.1 + 1e-9 else 'outside'} "
                         '0.1)')
        text = ('**What the literal model changes.** Optimum over all scenarios, '
                + '; '.join(parts) + '. The literal model marks the free space behind every '
                'wall it sees occupied; a p_space near 1 keeps those marks from turning free '
                'space into walls.')
        strong = [lm for lm, _ in pairs
                  if lit[lm].get('by_placement', {}).get('registered', {}).get(
                      'best', [0, 0])[1] >= 0.95]
        if strong:
            values = ' and '.join(f"{lit[m]['by_placement']['registered']['best'][1]:.2f}"
                                  for m in strong)
            text += (" With the registered drawing the literal model's optimum has p_space "
                     f"{values} ({', '.join(strong)}), as the paper's 1 for the accurate "
                     "model: that part of the paper's optimum can follow from its sensor model.")
        text += (" The paper's weak-model 0.4 / 0.75 (a prior that one reading overturns "
                 'both ways) is not explained by it. prior_slam maps with the sound model (the '
                 'cells beyond a hit are unobserved), so the shortlist above, not this one, is '
                 'the one to use with it.')
        out += ['', text]
    return out


def placement_scores(m: dict[str, Any], placement: str, building: str | None = None
                     ) -> tuple[float, float, tuple[float, float]] | None:
    """(best, at the paper's pair, best pair) of the mean F2 objective over the admissible
    pairs of one placement's scenarios (of one building when given)."""
    sel = [i for i, x in enumerate(m['scenarios'])
           if x.split()[2] == placement and (building is None or x.split()[0] == building)]
    if not sel:
        return None
    grid = np.round(np.arange(0.0, 1.0 + 1e-9, 0.05), 2)
    score = np.concatenate([np.asarray(m['final_by_scenario'])[sel],
                            np.asarray(m['mean_by_scenario'])[sel]]).mean(axis=0)
    allowed = (grid[:, None] < 0.5) & (grid[None, :] > 0.5)
    masked = np.where(allowed, score, -np.inf)
    best = float(masked.max())
    ti, tj = np.nonzero(masked >= best - 1e-9)   # ties: their centroid, as the shortlist
    pi, pj = (int(round(v / 0.05)) for v in m['paper'])
    return best, float(score[pi, pj]), (float(grid[ti].mean()), float(grid[tj].mean()))


def section_real(real: str | None, path: Path) -> str:
    text = ['## 5. Real data: Intel, MIT CSAIL and the TurtleBot 4 bag', '',
            '`prior-slam slam` (the FastSLAM core with its default parameters) on the real '
            'logs in ../shared/datasets, by benchmarks/real_logs.py: Kümmerle relations error '
            'on the Intel subset (GMapping\'s corrected poses scored on the same relations as '
            'the baseline), ATE after SE(2) alignment against GMapping\'s trajectory on MIT '
            'CSAIL, and the map of the real TurtleBot 4 bag beside the robot-made map. '
            'Published RBPF (GMapping) figures: Intel 0.070 ± 0.083 m, MIT CSAIL '
            '0.049 ± 0.049 m (METHOD section 9).', '']
    doc = None
    jpath = path.with_suffix('.json')
    if jpath.is_file():
        try:
            doc = json.loads(jpath.read_text(encoding='utf-8'))
        except ValueError:
            doc = None
    runs = (doc or {}).get('runs', [])
    intel = [r for r in runs if r.get('log') == 'intel']
    if intel:
        text += [f'Intel (seeds {[r.get("seed") for r in intel]}), Kümmerle relations error:',
                 '', '| trajectory | trans mean ± sd (m) | trans max (m) | rot mean ± sd (deg) '
                 '| relations |', '|---|---|---|---|---|']
        for name in intel[0]['relations']:
            e = [r['relations'][name] for r in intel]
            text.append(f"| {name} | {np.mean([x['trans_mean_m'] for x in e]):.4f} ± "
                        f"{np.mean([x['trans_std_m'] for x in e]):.4f} | "
                        f"{np.max([x['trans_max_m'] for x in e]):.3f} | "
                        f"{np.mean([x['rot_mean_deg'] for x in e]):.3f} ± "
                        f"{np.mean([x['rot_std_deg'] for x in e]):.3f} | {e[0]['relations']} |")
        m = intel[0].get('metrics', {})
        if 'run_seconds' in m:
            text.append(f"\n`prior-slam slam` on Intel: {m.get('updates')} updates, "
                        f"{m.get('particles')} particles, {m['run_seconds']:.1f} s run.")
        text.append('')
    csail = [r for r in runs if r.get('log') == 'csail']
    if csail:
        text += [f'MIT CSAIL (seeds {[r.get("seed") for r in csail]}), ATE after SE(2) '
                 "alignment against GMapping's trajectory:", '',
                 '| trajectory | ATE rmse (m) | max (m) |', '|---|---|---|']
        for name in csail[0]['ate']:
            e = [r['ate'][name] for r in csail]
            text.append(f"| {name} | {np.mean([x['rmse'] for x in e]):.3f} | "
                        f"{np.max([x['max'] for x in e]):.3f} |")
        text.append('')
    if real is not None:
        text += ['The benchmark\'s printed output:', '', '```', real.strip(), '```']
    elif not runs:
        text.append(f'No output of benchmarks/real_logs.py was found at `{path}` or `{jpath}`; '
                    f'run `{REAL_COMMAND}` and regenerate this page.')
    names = {'slam_intel': 'Intel (our map)', 'slam_csail': 'MIT CSAIL (our map)',
             'slam_turtlebot4': 'TurtleBot 4: our map beside the robot-made map'}
    found = sorted(IMAGES.glob('slam_*.png'))
    for img in found:
        text.append(f'\n![{names.get(img.stem, img.stem)}](images/{img.name})')
    if not found:
        text.append('\nNo map pictures (docs/images/slam_*.png) yet: the benchmark writes them '
                    'with `--images docs/images`.')
    return '\n'.join(text) + '\n'


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    ap.add_argument('--out', default=str(REPO / 'out' / 'experiments'))
    ap.add_argument('--real', default=str(REPO / 'out' / 'real_logs.txt'),
                    help='printed output of benchmarks/real_logs.py')
    ap.add_argument('--doc', default=str(REPO / 'docs' / 'RESULTS.md'))
    ap.add_argument('--real-only', action='store_true',
                    help='regenerate only the real-data section of an existing --doc (the '
                         'experiments\' cached runs are not needed)')
    ap.add_argument('--jobs', type=int, default=JOBS,
                    help='the --jobs the experiments were run with (for the text)')
    args = ap.parse_args(argv)
    set_jobs(args.jobs)
    global IMAGES  # noqa: PLW0603
    IMAGES = Path(args.doc).resolve().parent / 'images'   # the figures go beside the page
    real_path = Path(args.real)
    real = real_path.read_text(encoding='utf-8') if real_path.is_file() else None
    if args.real_only:
        doc_path = Path(args.doc)
        old = doc_path.read_text(encoding='utf-8') if doc_path.is_file() else ''
        head = old.split('\n## 5. Real data')[0]
        if not head.strip():
            print(f'make_results: {args.doc} has no sections to keep; run without --real-only',
                  file=sys.stderr)
            return 2
        note = ('This section was regenerated on its own (`--real-only`) from the latest '
                'benchmark output; sections 1-4 keep the cached runs they were generated '
                'from (sections 1, 2 and 4 map at known poses; section 3 ran the filter '
                'with the defaults of its time).')
        body = section_real(real, real_path).replace('\n\n', f'\n\n{note}\n\n', 1)
        write_text_atomic(args.doc, head.rstrip('\n') + '\n\n' + body)
        print(f'rewrote the real-data section of {args.doc}')
        return 0
    import matplotlib

    matplotlib.use('Agg')
    out = Path(args.out)
    parts = ['# Results', '',
             'Generated by `scripts/make_results.py` from the cached runs of '
             '`prior-slam experiments`; do not edit by hand.', '',
             f'Machine: {machine()}. Timings were taken while other work shared the two cores, '
             'so they are noisy.', '', wall_times(out), '',
             buildings_text(out), '',
             tours_text(out) + f'; bags stay in {_shown(out / "bags")}.', '',
             'Each section reports the last invocation of its experiment on this --out (its '
             'buildings and seeds; the runs of earlier invocations stay cached, so giving '
             'them all to `--buildings` reports them together).', '',
             'Regenerate (runs are cached per configuration and per source '
             'file they depend on, so a re-run only does what changed):', '', '```sh',
             *commands(out, Path(args.doc), real_path), '```', '']
    sections = (('informative', section_informative), ('wrong_priors', section_wrong),
                ('localisation', section_localisation), ('optimise', section_optimise))
    for name, fn in sections:
        doc = load(out, name)
        if doc is None:
            parts.append(f'## {name}\n\nNot run yet: `prior-slam experiments {name}`.\n')
        elif not succeeded(doc):
            line = nothing_succeeded(out, name, doc)
            print(f'make_results: {line}', file=sys.stderr)
            parts.append(f'## {TITLES[name]}\n\n{line}\n' + failures(doc))
        else:
            parts.append(fn(doc))
    previous = Path(args.doc).read_text(encoding='utf-8') if Path(args.doc).is_file() else ''
    kept = previous.split('\n## 5. Real data', 1)
    if real is None and not real_path.with_suffix('.json').is_file() and len(kept) == 2:
        # no benchmark output here: keep the section the last generation wrote from it
        body = '## 5. Real data' + kept[1]
        body = '\n\n'.join(x for x in body.split('\n\n')
                           if not (x.startswith('No output of benchmarks/real_logs.py')
                                   and 'this section is kept' in x))
        note = (f'No output of benchmarks/real_logs.py was found at `{real_path}` when this '
                'page was generated: this section is kept as the last generation with it '
                'wrote it.')
        parts.append(body.replace('\n\n', f'\n\n{note}\n\n', 1).rstrip('\n') + '\n')
        print(f'make_results: no {real_path}; kept the real-data section of {args.doc}',
              file=sys.stderr)
    else:
        parts.append(section_real(real, real_path))
    write_text_atomic(args.doc, '\n'.join(parts))
    print(f'wrote {args.doc}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
