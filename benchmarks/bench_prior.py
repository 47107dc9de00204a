"""Prior build time for a 9600 x 6800 px floor plan (target: under 5 s on this machine).

The plan is synthesised (outlined and filled walls, doors, text, furniture at 5 mm per pixel,
48 m x 34 m) so the benchmark runs anywhere; with --plan a real plan YAML is timed instead.
Prints the build time of each stage, the total, the pixel throughput and, as a baseline in the
same run, the as_is prior (binarise + rasterise only), so the ratio shows the extraction's cost.
Before that, the drawing's conversion to arrays (io.plan.image_to_ink, block by block): its time
and peak numpy memory against converting the whole image at once, the baseline.

    .venv/bin/python benchmarks/bench_prior.py [--plan PLAN.yaml] [--repeat 3]
"""
from __future__ import annotations

import argparse
import sys
import time
import tracemalloc

import cv2
import numpy as np

from prior_slam.core.prior import PriorConfig, build_prior
from prior_slam.io.plan import FloorPlan, _block_to_ink, image_to_ink, load_plan


def synthetic_image(width: int = 9600, height: int = 6800, res: float = 0.005,
                    seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    img = np.full((height, width, 3), 255, np.uint8)
    t = int(0.2 / res)
    cv2.rectangle(img, (100, 100), (width - 100, height - 100), (0, 0, 0), t)
    for x in range(1200, width - 200, 1600):                 # outlined partitions, 12 cm
        cv2.rectangle(img, (x, 100), (x + 24, height - 100), (40, 160, 40), 2)
        for y in range(700, height - 200, 1800):              # doorways with leaf and arc
            img[y:y + 180, x - 2:x + 27] = 255
            cv2.line(img, (x, y), (x - 180, y), (0, 0, 0), 2)
            cv2.ellipse(img, (x, y), (180, 180), 0, 90, 180, (0, 0, 0), 1)
    for _ in range(300):                                      # text and furniture
        x, y = int(rng.integers(300, width - 600)), int(rng.integers(300, height - 300))
        if rng.random() < 0.5:
            cv2.putText(img, 'ROOM 12', (x, y), cv2.FONT_HERSHEY_SIMPLEX, 2.0, (0, 0, 0), 3)
        else:
            cv2.rectangle(img, (x, y), (x + 300, y + 200), (200, 0, 200), 2)
    return img


def synthetic_plan(img: np.ndarray, res: float = 0.005) -> FloorPlan:
    rgb, ink = image_to_ink(img)
    return FloorPlan(path=None, image_path=None, rgb=rgb, ink=ink,  # type: ignore[arg-type]
                     resolution=res, origin=(0.0, 0.0, 0.0))


def conversion(img: np.ndarray) -> None:
    """Time and peak numpy memory of image_to_ink against the whole image at once."""
    peaks = {}
    for name, fn in (('whole image', _block_to_ink), ('by blocks', image_to_ink)):
        tracemalloc.start()
        t0 = time.perf_counter()
        fn(img)
        dt = time.perf_counter() - t0
        peaks[name] = tracemalloc.get_traced_memory()[1] / 2**20
        tracemalloc.stop()
        print(f'image_to_ink, {name:>11}: {dt:6.2f} s, peak {peaks[name]:7.0f} MiB')
    print(f'peak memory ratio, by blocks / whole image: '
          f'{peaks["by blocks"] / peaks["whole image"]:.2f}')


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--plan', default=None)
    ap.add_argument('--repeat', type=int, default=3)
    args = ap.parse_args(argv)
    if args.plan:
        plan = load_plan(args.plan)
    else:
        img = synthetic_image()
        conversion(img)
        plan = synthetic_plan(img)
        del img
    h, w = plan.shape
    print(f'plan {w} x {h} px at {plan.resolution} m/px; best of {args.repeat} runs')
    results = {}
    for extraction in ('as_is', 'extracted'):
        best = float('inf')
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            prior = build_prior(plan, PriorConfig(extraction=extraction))
            best = min(best, time.perf_counter() - t0)
        results[extraction] = best
        s = prior.spec
        print(f'{extraction:>10}: {best:6.2f} s  ({w * h / best / 1e6:6.1f} Mpx/s) -> '
              f'{s.width} x {s.height} cells, {int(prior.walls.sum())} wall cells')
    target = 5.0
    ok = results['extracted'] < target
    print(f'extracted / as_is time ratio: {results["extracted"] / results["as_is"]:.2f}')
    print(f'target < {target} s for the extracted prior: {"met" if ok else "MISSED"}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
