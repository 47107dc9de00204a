"""The thesis's experiments, one module each, run through the real pipeline.

``prior-slam experiments NAME|all`` runs them; results go to OUT/NAME/results.json and every
run is cached under OUT/cache by its configuration (experiments/runner.py), so a re-run only
does what changed. scripts/make_results.py turns the results into docs/RESULTS.md.
"""
from __future__ import annotations

EXPERIMENTS = {
    'informative': 'prior_slam.experiments.informative',
    'wrong_priors': 'prior_slam.experiments.wrong_priors',
    'localisation': 'prior_slam.experiments.localisation',
    'optimise': 'prior_slam.experiments.optimise',
}
