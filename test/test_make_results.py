"""scripts/make_results.py on a user's own runs: the commands it prints, failed invocations and
the verdicts on buildings other than the bundled ones."""
from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope='module')
def mr():
    spec = importlib.util.spec_from_file_location('make_results', REPO / 'scripts'
                                                  / 'make_results.py')
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def write_results(out: Path, name: str, doc: dict) -> None:
    (out / name).mkdir(parents=True, exist_ok=True)
    (out / name / 'results.json').write_text(json.dumps(doc))


def user_run(tmp_path: Path, **inv) -> dict:
    return {'cwd': str(tmp_path), 'out': 'exp', 'seeds': [0], 'jobs': 1, 'full': False,
            'buildings': ['bldg/house.yaml'],
            'tours': {'house': ['--walls', 'extracted', '--duration', '90']}, **inv}


def loc_row(building: str, prior: str, ate: float) -> dict:
    return {'building': building, 'proposal': 'motion', 'prior': prior, 'ate': {'rmse': ate},
            'ate_aligned': {'rmse': ate}, 'odometry_ate_aligned': {'rmse': 0.05},
            'updates': 17, 'scans': 17, 'seed': 0}


def test_commands_reproduce_the_users_invocation_from_where_it_ran(tmp_path, mr) -> None:
    out = tmp_path / 'exp'
    for name in mr.EXPERIMENTS:
        write_results(out, name, {'experiment': name, 'seeds': [0], 'rows': [], 'wall_s': 1.0,
                                  'invocation': user_run(tmp_path)})
    lines = mr.commands(out, out / 'REPORT.md', mr.DEFAULT_REAL)
    assert lines[0] == f'cd {tmp_path}'
    assert lines[1].endswith(' experiments all --seeds 0 --jobs 1 --out exp --buildings '
                             'bldg/house.yaml')
    prior = lines[1].split()[0]
    assert Path(tmp_path, prior).resolve() == REPO / '.venv' / 'bin' / 'prior-slam'
    me = lines[-1].split()
    assert Path(tmp_path, me[1]).resolve() == REPO / 'scripts' / 'make_results.py'
    assert me[2:] == ['--out', 'exp', '--doc', 'exp/REPORT.md']
    assert '`--jobs 1`' in mr.wall_times(out) and '--jobs 2' not in mr.wall_times(out)
    # one experiment run otherwise: each command as it was run
    write_results(out, 'optimise', {'experiment': 'optimise', 'seeds': [0, 1], 'models': {},
                                    'wall_s': 1.0,
                                    'invocation': user_run(tmp_path, seeds=[0, 1], jobs=2,
                                                           full=True)})
    lines = mr.commands(out, out / 'REPORT.md', mr.DEFAULT_REAL)
    assert [x for x in lines if 'experiments optimise' in x][0].endswith(
        'experiments optimise --seeds 0 1 --jobs 2 --out exp --full --buildings bldg/house.yaml')
    assert '`--jobs` as in the commands below' in mr.wall_times(out)


def test_commands_of_the_repositorys_own_page_stay_relative(tmp_path, mr) -> None:
    out = tmp_path / 'exp'
    write_results(out, 'informative', {
        'experiment': 'informative', 'seeds': [0, 1], 'rows': [], 'wall_s': 1.0,
        'invocation': {'cwd': str(REPO), 'out': 'out/experiments', 'seeds': [0, 1],
                       'jobs': 2, 'full': False, 'buildings': None, 'tours': {}}})
    lines = mr.commands(out, mr.DEFAULT_DOC, mr.DEFAULT_REAL)
    assert lines[0] == '.venv/bin/prior-slam experiments informative --seeds 0 1 --jobs 2'
    assert lines[-1].startswith('.venv/bin/python scripts/make_results.py --out ')


def test_no_successful_run_is_one_line_not_a_traceback(tmp_path, mr, capsys) -> None:
    out = tmp_path / 'exp'
    failed = ["FAILED  simulate junk 3pp seed 0: RuntimeError: plan YAML: missing field 'image'"]
    write_results(out, 'informative', {'experiment': 'informative', 'seeds': [0], 'rows': [],
                                       'failed': failed, 'wall_s': 1.0,
                                       'invocation': user_run(tmp_path,
                                                              buildings=['bad/junk.yaml'])})
    doc = out / 'REPORT.md'
    assert mr.main(['--out', str(out), '--doc', str(doc), '--real', str(tmp_path / 'none')]) == 0
    err = [x for x in capsys.readouterr().err.splitlines() if 'no successful run' in x]
    assert len(err) == 1 and err[0].startswith('make_results: informative: ')
    assert ('prior-slam experiments informative --seeds 0 --buildings bad/junk.yaml --out exp'
            in err[0]) and "missing field 'image'" in err[0]
    assert 'informative: no successful run' in doc.read_text(encoding='utf-8')


def test_a_users_building_gets_its_own_target_and_no_bundled_prose(tmp_path, mr) -> None:
    row = {'building': 'house', 'readings': 1, 'resolution': 0.05, 'seed': 0,
           'gain_final_registered': {'relative': 5.9, 'points': 0.84},
           'gain_mean_registered': {'relative': 9.6, 'points': 0.89},
           'gain_final_misregistered': {'relative': 0.1, 'points': 0.05},
           'gain_final': {'relative': 6.0, 'points': 0.85}}
    text = mr.own_target([row, dict(row, building='arena')])
    assert text.count('your building') == 1
    assert "house (your building), 1 reading per pose, 0.05 m" in text
    assert "+590% (+0.840 points) on the final F2" in text and "above the thesis's 20%" in text
    assert 'placed by eye +10% (+0.050), not above 20%' in text
    loc = {'seeds': [0], 'wall_s': 1.0,
           'rows': [loc_row('house', p, a) for p, a in (('as_is', 0.1), ('extracted', 0.1),
                                                       ('none', 1.2))]}
    text = mr.section_localisation(loc)
    assert 'bundled' not in text and 'On your building (house)' in text
    loc['rows'] += [loc_row('arena', p, a) for p, a in (('as_is', 0.1), ('extracted', 0.1),
                                                       ('none', 1.2))]
    assert 'The bundled drawings (arena) are clean' in mr.section_localisation(loc)


def test_report_names_each_buildings_tour_and_the_users_plan(tmp_path, mr) -> None:
    out = tmp_path / 'exp'
    write_results(out, 'wrong_priors', {
        'experiment': 'wrong_priors', 'seeds': [0], 'wall_s': 1.0,
        'rows': [{'building': 'house'}], 'invocation': user_run(
            tmp_path, buildings=['arena', 'bldg/house.yaml'],
            tours={'arena': [], 'house': ['--no-spin', '--stop-spacing', '1.0']})})
    tours = mr.tours_text(out)
    assert "house: `--no-spin --stop-spacing 1.0` (its plan's `tour:`)" in tours
    assert 'arena: the whole tour' in tours and '`tour:`' in tours
    assert 'house (your floor plan bldg/house.yaml' in mr.buildings_text(out)
