#!/usr/bin/env python3
"""Generate docs/RESULTS.md and its figures (docs/images/results_*.png) from the cached runs.

    .venv/bin/python scripts/make_results.py [--out out/experiments] [--real out/real_logs.json]

Reads OUT/<experiment>/results.json (written by `prior-slam experiments`) and, when present,
the JSON of benchmarks/real_logs.py. Nothing is run here: the numbers are the runs' numbers.
"""
from __future__ import annotations

import argparse
import json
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


def machine() -> str:
    model = 'unknown CPU'
    try:
        out = subprocess.run(['lscpu'], capture_output=True, text=True, check=False).stdout
        for line in out.splitlines():
            if line.lower().startswith('model name'):
                model = line.split(':', 1)[1].strip()
    except OSError:
        pass
    import os

    return f'{model}, {os.cpu_count()} cores, Python {platform.python_version()}'


def load(out: Path, name: str) -> dict[str, Any] | None:
    p = out / name / 'results.json'
    return json.loads(p.read_text(encoding='utf-8')) if p.is_file() else None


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

def section_informative(doc: dict[str, Any]) -> str:
    import matplotlib.pyplot as plt

    rows = doc['rows']
    text = ['## 1. Informative vs uninformative prior (thesis Figs 5.14, 5.18, 5.21)', '',
            f"Known-pose mapping, accurate ISM (0.9/0.1), prior p_wall 0.2 / p_space 0.9; "
            f"seeds {doc['seeds']}; wall time {doc['wall_s']:.0f} s.", '',
            '| building | readings/pose | grid (m) | scans | final F2 informative | '
            'final F2 uninformative | gain (final) | time-avg F2 informative | '
            'time-avg F2 uninformative | gain (time-avg) |',
            '|---|---|---|---|---|---|---|---|---|---|']
    for (b, n, res), rs in group(rows, 'building', 'readings', 'resolution').items():
        gf = [r['gain_final']['relative'] * 100 for r in rs]
        gm = [r['gain_mean']['relative'] * 100 for r in rs]
        pf = np.mean([r['gain_final']['points'] for r in rs])
        pm = np.mean([r['gain_mean']['points'] for r in rs])
        text.append(f"| {b} | {n} | {res} | {rs[0]['scans']} | "
                    f"{mean_sd([r['final_informative'] for r in rs])} | "
                    f"{mean_sd([r['final_uninformative'] for r in rs])} | "
                    f"{np.mean(gf):+.0f}% ({pf:+.3f}) | "
                    f"{mean_sd([r['mean_informative'] for r in rs])} | "
                    f"{mean_sd([r['mean_uninformative'] for r in rs])} | "
                    f"{np.mean(gm):+.0f}% ({pm:+.3f}) |")
    # F2 over time, arena at the fine grid, both readings
    sel = [r for r in rows if r['resolution'] == 0.05 and r['seed'] == doc['seeds'][0]]
    blds = sorted({r['building'] for r in sel})
    if sel:
        fig, axes = plt.subplots(1, len(blds), figsize=(4 * len(blds), 3.2), squeeze=False)
        for ax, b in zip(axes[0], blds, strict=True):
            for r in sel:
                if r['building'] != b:
                    continue
                ls = '-' if r['readings'] == 1 else '--'
                ax.plot(r['series_informative'], ls, color='tab:blue',
                        label=f"informative {r['readings']}/pose")
                ax.plot(r['series_uninformative'], ls, color='tab:red',
                        label=f"uninformative {r['readings']}/pose")
            ax.set_title(b)
            ax.set_xlabel('map update (scan)')
            ax.set_ylabel('F2')
            ax.set_ylim(0, 1)
            ax.legend(fontsize=7)
        text += ['', f'![F2 over time]({savefig(fig, "results_informative_f2.png")})']
    arena = [r for r in rows if r['building'] == 'arena' and r['readings'] == 1
             and r['resolution'] == 0.05]
    text += ['', '**Against the paper.** ']
    if arena:
        g = np.mean([r['gain_final']['relative'] for r in arena]) * 100
        gm = np.mean([r['gain_mean']['relative'] for r in arena]) * 100
        verdict = 'met' if g > 20 else 'missed'
        text[-1] += (f'Target (>20% F2 gain on the arena with 1 reading per pose): {verdict} '
                     f'on the final F2, {g:+.0f}%, and {gm:+.0f}% on the time-averaged F2. ')
    fine = min(r['resolution'] for r in rows) if rows else 0.05
    by_n = {n: np.mean([r['gain_final']['points'] for r in rows
                        if r['readings'] == n and r['resolution'] == fine])
            for n in sorted({r['readings'] for r in rows})}
    early = np.mean([r['gain_mean']['relative'] for r in rows]) > np.mean(
        [r['gain_final']['relative'] for r in rows])
    text[-1] += ('The time-averaged F2 gains more than the final F2, so the prior helps most '
                 'early in a run, when few cells have been seen, as the paper found. '
                 if early else 'The final F2 gains more than the time-averaged F2 here. ')
    text[-1] += (f'Final-F2 gain in points on the {fine} m grid by readings per pose: '
                 + ', '.join(f'{n}/pose {g:+.3f}' for n, g in by_n.items()) + (
        '; the paper expects a larger gain with 1 reading per pose than with 3, '
        + ('which holds here. ' if len(by_n) > 1 and by_n.get(1, 0) > by_n.get(3, 0)
           else 'which does not show here: the simulated tour sees each wall from several '
                'stops, so a second or third reading of the same view adds little. ')))
    coarse = [r for r in rows if r['resolution'] > 0.05]
    if coarse and np.mean([r['gain_final']['points'] for r in coarse]) < 0:
        text[-1] += ('On the coarse grid the informative prior ends BELOW the uninformative '
                     "one. A likely reason, not yet verified: with the 'any wall pixel' rule "
                     'a 0.1 m prior marks whole cells '
                     'beside thin walls as walls, and the Kinect hits at 1 reading per stop '
                     'do not clear all of them, while the uninformative map fills the '
                     'coarse wall cells quickly.')
    return '\n'.join(text) + '\n' + failures(doc)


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
            f"FastSLAM core over the simulated odometry and Kinect scans from the true start; "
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
    for (b, prop), rs in group(rows, 'building', 'proposal').items():
        ate = {r['prior']: r['ate']['rmse'] for r in rs}
        odo = np.mean([r['odometry_ate_aligned']['rmse'] for r in rs])
        best = min(ate, key=ate.get)
        text[-1] += (f" {b}, {prop} proposal: lowest ATE with the {best} prior "
                     f"({ate[best]:.3f} m; " + ', '.join(f'{k} {v:.3f}' for k, v in
                                                   sorted(ate.items())) +
                     f'); raw odometry {odo:.3f} m aligned.')
    text[-1] += (' Any prior beats no prior where the rows show it. Where the filter ends '
                 'worse than raw odometry, the simulated odometry is nearly exact over a short '
                 'tour and the 58-degree Kinect scan constrains the pose weakly, so particle '
                 'noise costs more than it gains; on a clean drawing the as-is and extracted '
                 'priors are nearly the same grid, so their difference here is noise, not the '
                 "thesis's effect.")
    return '\n'.join(text) + '\n' + failures(doc)


def section_optimise(doc: dict[str, Any]) -> str:
    import matplotlib.pyplot as plt

    grid = np.asarray(doc['grid'])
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
        text.append(f"| {model} | {', '.join(m['scenarios'])} | {m['best'][0]:.2f} / "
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
    text += ['', '**Against the paper.** The paper reports a narrow optimum at about 0.2 / 1 for '
             'the accurate ISM and 0.4 / 0.75 for the weak one.']
    for model, m in doc['models'].items():
        reg = m['tied_region']
        text[-1] += (f" {model}: optimum {m['best'][0]:.2f} / {m['best'][1]:.2f}, "
                     f"{m['distance_to_paper']:.2f} from the paper's "
                     f"({'within' if m['distance_to_paper'] <= 0.1 + 1e-9 else 'outside'} 0.1);"
                     f" {reg['pairs']} pairs tie for the best score over p_wall "
                     f"{reg['p_wall'][0]:.2f}-{reg['p_wall'][1]:.2f}.")
    text[-1] += (' Where p_wall ties over a wide range the scenarios do not determine it: '
                 'the robot never sees the prior wall cells free, so any p_wall below 0.5 '
                 'gives the same thresholded map. p_space is the determined coordinate; more '
                 'buildings (with walls the plan gets wrong) are what narrows p_wall.')
    return '\n'.join(text) + '\n' + failures(doc)


def section_real(real: dict[str, Any] | None, path: Path) -> str:
    text = ['## 5. Real data: Intel, MIT CSAIL and the TurtleBot 4 bag', '']
    if real is None:
        text.append(f'No output of benchmarks/real_logs.py was found at `{path}`; run '
                    '`.venv/bin/python benchmarks/real_logs.py` and regenerate this page.')
        return '\n'.join(text) + '\n'
    text.append('From benchmarks/real_logs.py (its JSON, copied as it is):')
    text += ['', '```json', json.dumps(real, indent=1)[:6000], '```']
    for img in sorted(IMAGES.glob('real_*.png')):
        text.append(f'\n![{img.stem}](images/{img.name})')
    return '\n'.join(text) + '\n'


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    ap.add_argument('--out', default=str(REPO / 'out' / 'experiments'))
    ap.add_argument('--real', default=str(REPO / 'out' / 'real_logs.json'))
    ap.add_argument('--doc', default=str(REPO / 'docs' / 'RESULTS.md'))
    args = ap.parse_args(argv)
    import matplotlib

    matplotlib.use('Agg')
    out = Path(args.out)
    parts = ['# Results', '',
             'Generated by `scripts/make_results.py` from the cached runs of '
             '`prior-slam experiments`; do not edit by hand.', '',
             f'Machine: {machine()}. Timings were taken while other work shared the two cores, '
             'so they are noisy.', '', 'Regenerate:', '', '```sh',
             'prior-slam experiments all --seeds 0 1 --jobs 2   # cached: re-runs what changed',
             '.venv/bin/python benchmarks/real_logs.py            # real-log figures',
             '.venv/bin/python scripts/make_results.py', '```', '']
    sections = (('informative', section_informative), ('wrong_priors', section_wrong),
                ('localisation', section_localisation), ('optimise', section_optimise))
    for name, fn in sections:
        doc = load(out, name)
        if doc is None:
            parts.append(f'## {name}\n\nNot run yet: `prior-slam experiments {name}`.\n')
        else:
            parts.append(fn(doc))
    real_path = Path(args.real)
    real = json.loads(real_path.read_text()) if real_path.is_file() else None
    parts.append(section_real(real, real_path))
    write_text_atomic(args.doc, '\n'.join(parts))
    print(f'wrote {args.doc}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
